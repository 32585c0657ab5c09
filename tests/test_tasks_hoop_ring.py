"""Basketball and RingToss (Table I): scripted experts, success predicates, rendering, collection,
and the compound/fixed scene objects leaving the existing scenes' MJCF unchanged."""
import hashlib

import numpy as np
import pytest

from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.collection import run_collect
from diffusion_framework.sim.scene import SceneSpec, build_scene_xml
from diffusion_framework.sim.tasks.ring_toss import BASE_TOP
from diffusion_framework.sim.world import run_expert_episode
from helpers_env import compose_collect, sim_world, task_config

TASKS = ["basketball", "ring_toss"]
# build_scene_xml of the existing tasks before compound and fixed objects were added
EXISTING_SCENE_MD5 = {"pick_place": "b932d56e840d3278463254152b243b9d",
                      "block_pick": "40dc937efe4fe7503f31eb57bd2446a2"}


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_expert_success_rate(task):
    world = sim_world(task)
    n_cases = world.task.n_cases
    results = [run_expert_episode(world, case=i % n_cases, seed=1000 + i) for i in range(200)]
    rate = sum(ok for ok, _ in results) / len(results)
    assert rate >= 0.95, f"{task}: expert succeeded in {rate:.0%} of 200 episodes; failed seeds " \
        f"{[1000 + i for i, (ok, _) in enumerate(results) if not ok]}"
    assert max(t for _, t in results) < world.task.time_limit_s / 1.5  # the limit is ~2x an episode


@pytest.mark.parametrize("name", sorted(EXISTING_SCENE_MD5))
def test_existing_scenes_are_unchanged(name):
    xml = build_scene_xml(SceneSpec(objects=sim_world(name).task.objects))
    assert hashlib.md5(xml.encode()).hexdigest() == EXISTING_SCENE_MD5[name]


def _settle(sim, seconds=0.5):
    sim.step_until(sim.time + seconds)


def test_basketball_ball_in_the_cup_succeeds_beside_the_hoop_it_does_not():
    world = sim_world("basketball")
    world.reset(0, seed=0)
    sim, task = world.sim, world.task
    assert not world.is_success()
    hoop = sim.object_pos("hoop")
    sim.set_object_pose("ball", [hoop[0] + 0.15, hoop[1]])  # on the table beside the hoop
    _settle(sim)
    assert not world.is_success()
    sim.set_object_pose("ball", [hoop[0], hoop[1], 0.25])  # dropped above the rim
    _settle(sim, 1.5)
    assert world.is_success() and task.step_done(sim, task.steps[0])


def test_ring_toss_rings_on_the_peg_succeed_beside_it_they_do_not():
    world = sim_world("ring_toss")
    world.reset(0, seed=0)
    sim, task = world.sim, world.task
    assert not world.is_success()
    peg, h = sim.object_pos("peg"), sim.object_spec("red_ring").half_height
    floor = peg[2] - sim.object_spec("peg").half_height + BASE_TOP
    sim.set_object_pose("red_ring", [peg[0] + 0.01, peg[1], floor + h + 0.001])
    sim.set_object_pose("yellow_ring", [peg[0] + 0.16, peg[1]])  # on the table beside the peg
    _settle(sim)
    assert task.step_done(sim, task.steps[0]) and not task.step_done(sim, task.steps[1])
    assert not world.is_success()
    sim.set_object_pose("yellow_ring", [peg[0], peg[1] - 0.01, floor + 3 * h + 0.002])
    _settle(sim)
    assert world.is_success()


@pytest.mark.parametrize("task", TASKS)
def test_each_task_renders_both_cameras(task):
    world = sim_world(task, "task.image_size=[32,32]", render=True)
    try:
        world.reset(0, seed=0)
        for cam in ("camera_0", "camera_1"):
            img = world.sim.render(cam)
            assert img.shape == (32, 32, 3) and img.std() > 5
    finally:
        world.close()


@pytest.mark.parametrize("task", TASKS)
def test_collecting_with_noise_injection(task, tmp_path):
    cfg = compose_collect([f"dataset_path={tmp_path / 'demo.zarr'}", "operator=alice", "progress=false",
                           "env.render=false", f"task={task}", "n_episodes=2", "teleop.noise_std_m=0.02"])
    summary = run_collect(cfg)
    assert summary.saved == 2 and summary.discarded_failed == 0
    with ReplayBuffer.open(cfg.dataset_path) as rb:
        assert rb.n_episodes == 2 and all(rb.episode_meta(i)["task"] == task for i in range(2))


@pytest.mark.parametrize("task", TASKS)
def test_config_carries_the_paper_row(task):
    cfg = task_config(task)
    assert cfg.n_cases == cfg.paper.n_cases and cfg.paper.n_demos == 100
    assert cfg.dataset_path == f"data/{task}.zarr" and cfg.sim.task == task
    assert np.isclose(cfg.paper.avg_length_s, {"basketball": 22.07, "ring_toss": 40.28}[task])
