"""What every one of the paper's ten tasks must do: carry Table I's facts, render both cameras, collect
with injected noise, and have a scripted expert that succeeds on every case (its first seeded episode of
bench/experts.py's 200, state-only). bench/experts.py measures the rate on all 200 (>= 0.95 for each task)."""
import pytest

from diffusion_framework.data.contract import CAMERA_KEYS
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.collection import run_collect
from diffusion_framework.sim.world import run_expert_episode
from helpers_env import compose_collect, sim_world, task_config

# Table I (shared/paper/table1_tasks.csv): task -> (cases, demos, mean demonstration length in s)
TABLE1 = {"pick_place": (10, 280, 16.35), "block_pick": (10, 330, 24.02), "basketball": (2, 100, 22.07),
          "ring_toss": (10, 100, 40.28), "cup_stack": (10, 200, 28.49), "shape_distinguish": (10, 120, 12.73),
          "which_cube": (10, 80, 29.69), "pick_small": (6, 60, 11.93), "pick_big": (6, 120, 11.88),
          "pick_big_v2": (12, 240, 12.00)}


@pytest.mark.parametrize("task", TABLE1)
def test_the_config_carries_the_papers_facts(task):
    cfg = task_config(task)
    cases, demos, length_s = TABLE1[task]
    assert cfg.n_cases == cfg.paper.n_cases == cases and cfg.paper.n_demos == demos
    assert cfg.paper.avg_length_s == pytest.approx(length_s) and cfg.time_limit_s > length_s
    assert cfg.dataset_path == f"data/{task}.zarr" and cfg.name == cfg.sim.task == task


@pytest.mark.parametrize("task", TABLE1)
def test_the_task_renders_both_cameras(task):
    world = sim_world(task, "task.image_size=[32,32]", render=True)
    try:
        world.reset(0, seed=0)
        for camera in CAMERA_KEYS:
            image = world.sim.render(camera)
            assert image.shape == (32, 32, 3) and image.std() > 5, camera
    finally:
        world.close()


@pytest.mark.parametrize("task", TABLE1)
def test_collecting_with_injected_noise_saves_both_episodes(tmp_path, task):
    cfg = compose_collect([f"dataset_path={tmp_path / 'demo.zarr'}", "operator=alice", "progress=false",
                           f"task={task}", "n_episodes=2", "env.render=false", "teleop.noise_std_m=0.02"])
    summary = run_collect(cfg)
    assert summary.saved == 2 and summary.discarded_failed == 0
    with ReplayBuffer.open(cfg.dataset_path) as rb:
        assert rb.n_episodes == 2 and all(rb.episode_meta(i)["task"] == task and rb.episode_meta(i)["success"]
                                          for i in range(2))


@pytest.mark.parametrize("task", TABLE1)
def test_the_expert_succeeds_on_every_case_within_the_time_limit(task):
    world = sim_world(task)
    try:
        cases = world.task.n_cases
        results = [run_expert_episode(world, case=i, seed=1000 + i) for i in range(cases)]  # bench/experts.py's first
    finally:
        world.close()
    failed = [(case, 1000 + case) for case, (ok, _) in enumerate(results) if not ok]
    assert not failed, f"{task}: the expert failed (case, seed) {failed}; bench/experts.py --tasks {task} gives the rate"
    assert max(t for _, t in results) < world.task.time_limit_s
