"""CupStack and ShapeDistinguish (Table I): expert reliability, success predicates, cameras, collection."""
import mujoco
import numpy as np
import pytest

from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.collection import run_collect
from diffusion_framework.sim.tasks.shape_distinguish import CARDS, MATCH
from diffusion_framework.sim.world import run_expert_episode
from helpers_env import compose_collect, sim_world

TASKS = ["cup_stack", "shape_distinguish"]


def settle(sim, seconds=0.5):
    mujoco.mj_forward(sim.model, sim.data)
    sim.step_until(sim.time + seconds)


@pytest.mark.slow
@pytest.mark.parametrize("task", TASKS)
def test_expert_success_rate(task):
    world = sim_world(task)
    results = [run_expert_episode(world, case=i % world.task.n_cases, seed=1000 + i) for i in range(200)]
    rate = np.mean([ok for ok, _ in results])
    assert rate >= 0.95, f"{task}: expert succeeded in {rate:.0%} of 200 episodes; failed seeds " \
        f"{[1000 + i for i, (ok, _) in enumerate(results) if not ok]}"
    assert max(t for _, t in results) < world.task.time_limit_s


def stack(sim, bottom_to_top, xy=(0.05, 0.1)):
    z = 0.0
    for name in bottom_to_top:
        h = sim.object_spec(name).half_height
        sim.set_object_pose(name, (*xy, z + h + 0.0005), 0.0)
        z += 2 * h + 0.001
    settle(sim)


def test_cup_stack_needs_the_tower_in_order():
    world = sim_world("cup_stack")
    world.reset(0, seed=0)
    assert not world.is_success()
    stack(world.sim, ["blue_cup", "unpainted_cup", "purple_cup"])
    assert not world.is_success()
    stack(world.sim, ["purple_cup", "blue_cup", "unpainted_cup"])
    assert not world.is_success()
    stack(world.sim, ["blue_cup", "purple_cup", "unpainted_cup"])
    assert world.is_success()
    world.sim.set_object_pose("unpainted_cup", (-0.1, -0.1))  # second step undone
    settle(world.sim)
    assert not world.is_success()


def put_on_plate(sim, name, offset=(0.0, 0.0)):
    plate = sim.object_pos("plate")
    top = plate[2] + sim.object_spec("plate").half_height
    sim.set_object_pose(name, (*(plate[:2] + offset), top + sim.object_spec(name).half_height + 0.001), 0.0)
    settle(sim)


def test_shape_distinguish_needs_the_matching_shape_alone_on_the_plate():
    world = sim_world("shape_distinguish")
    world.reset(0, seed=0)
    task, sim = world.task, world.sim
    match = MATCH[task.shown_shape(sim)]
    wrong = next(f for f in MATCH.values() if f != match)
    assert not world.is_success()
    put_on_plate(sim, wrong)
    assert not world.is_success()
    put_on_plate(sim, match, offset=(0.0, -0.035))
    assert not world.is_success()  # the wrong shape is still on the plate
    sim.set_object_pose(wrong, (-0.12, 0.22))
    put_on_plate(sim, match)
    assert world.is_success()


def test_cases_show_different_cards_and_the_spare_cards_stay_hidden():
    world = sim_world("shape_distinguish", "task.image_size=[32,32]", render=True)
    task, sim = world.task, world.sim
    shown = []
    for case in range(task.n_cases):
        world.reset(case, seed=0)
        shown.append(task.shown_shape(sim))
    assert set(shown) == {"circle", "square", "rectangle"}  # the policy has to look at the card
    a, b = 0, shown.index(next(s for s in shown if s != shown[0]))
    images = {}
    for case in (a, b):
        world.reset(case, seed=0)
        images[case] = {c: sim.render(c).copy() for c in ("camera_0", "camera_1")}
        hidden = [c for c in CARDS if c != f"card_{shown[case]}"]
        for card in hidden:  # the spare cards under the plate: taking them away changes no pixel
            sim.data.qpos[sim._obj_qadr[card] + 2] = -1.0
        mujoco.mj_forward(sim.model, sim.data)
        assert all(np.array_equal(sim.render(c), images[case][c]) for c in ("camera_0", "camera_1"))
        sim.set_object_pose(f"card_{shown[case]}", (0.0, 0.0, -1.0))  # ... while the shown card shows
        mujoco.mj_forward(sim.model, sim.data)
        assert not np.array_equal(sim.render("camera_0"), images[case]["camera_0"])
    assert not np.array_equal(images[a]["camera_0"], images[b]["camera_0"])
    world.close()


def test_cup_stack_renders_both_cameras():
    world = sim_world("cup_stack", "task.image_size=[32,32]", render=True)
    world.reset(3, seed=0)
    for camera in ("camera_0", "camera_1"):
        image = world.sim.render(camera)
        assert image.shape == (32, 32, 3) and image.std() > 5
    world.close()


@pytest.mark.parametrize("task", TASKS)
def test_noisy_collection_saves_successful_episodes(tmp_path, task):
    cfg = compose_collect([f"dataset_path={tmp_path / 'demo.zarr'}", "operator=alice", "progress=false",
                           f"task={task}", "task.image_size=[32,32]", "n_episodes=2", "teleop.noise_std_m=0.02"])
    summary = run_collect(cfg)
    assert summary.saved == 2 and summary.discarded_failed == 0
    with ReplayBuffer.open(cfg.dataset_path) as rb:
        assert rb.n_episodes == 2 and rb.episode_meta(1)["task"] == task and rb.episode_meta(1)["success"]
        assert rb.get_episode(0, keys=["camera_0"])["camera_0"].shape[1:] == (32, 32, 3)
