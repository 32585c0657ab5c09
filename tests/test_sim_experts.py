"""Each task's scripted expert succeeds in >= 95% of 50 seeded episodes (state-only simulation).

Marked slow (~10-30 s per task on the shared CPUs); it still runs in CI.
"""
import pytest

from diffusion_framework.sim.world import run_expert_episode
from helpers_env import sim_world


@pytest.mark.slow
@pytest.mark.parametrize("task", ["pick_place", "block_pick"])
def test_expert_success_rate(task):
    world = sim_world(task, "task.time_limit_s=40")
    results = [run_expert_episode(world, case=i % 10, seed=1000 + i)[0] for i in range(50)]
    rate = sum(results) / len(results)
    assert rate >= 0.95, f"{task}: expert succeeded in {rate:.0%} of 50 episodes; failed seeds " \
        f"{[1000 + i for i, ok in enumerate(results) if not ok]}"
