"""The scripted experts' success rate: each task's expert on `--episodes` seeded episodes (seeds 1000..,
cases in turn), state-only, with a Wilson interval and the failed seeds.

    python bench/experts.py [--tasks pick_place,ring_toss] [--episodes 200]

One JSON object per task per line. Target (what issue 26's demonstrations rest on): >= 0.95 for every task.
The test suite runs the first episode of each case (tests/test_sim_experts.py); this runs all 200 (about
15 minutes for the ten tasks on one core).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "osmesa")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from diffusion_framework.configs import compose_config  # noqa: E402
from diffusion_framework.env.factory import make_world  # noqa: E402
from diffusion_framework.eval.vpr import wilson_interval  # noqa: E402
from diffusion_framework.studies.table1 import TASKS  # noqa: E402
from diffusion_framework.sim.world import run_expert_episode  # noqa: E402

FIRST_SEED = 1000


def expert_episodes(task: str, n: int) -> list[tuple[int, int, bool, float]]:
    """(case, seed, success, duration_s) of the task's expert on n episodes, cases in turn."""
    world = make_world(compose_config("collect", ["operator=bench", f"task={task}"]).task, render=False)
    try:
        cases = world.task.n_cases
        return [(i % cases, FIRST_SEED + i, *run_expert_episode(world, case=i % cases, seed=FIRST_SEED + i))
                for i in range(n)]
    finally:
        world.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default=",".join(TASKS), help="comma-separated (default: the ten)")
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    for task in args.tasks.split(","):
        start = time.perf_counter()
        episodes = expert_episodes(task, args.episodes)
        wins = sum(ok for _, _, ok, _ in episodes)
        low, high = wilson_interval(wins, len(episodes))
        print(json.dumps({"bench": "expert_success", "task": task, "episodes": len(episodes), "success": wins,
                          "rate": round(wins / len(episodes), 4), "wilson95": [round(low, 4), round(high, 4)],
                          "max_duration_s": round(max(t for *_, t in episodes), 2),
                          "failed_seeds": [s for _, s, ok, _ in episodes if not ok],
                          "wall_s": round(time.perf_counter() - start, 1)}), flush=True)


if __name__ == "__main__":
    main()
