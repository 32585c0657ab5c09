"""The size tasks of Table I (PickSmall, PickBig, PickBigV2, WhichCube): configs, success predicate,
rendering, collection with injected noise, and the scripted expert's success rate."""
import numpy as np
import pytest

from diffusion_framework.data.contract import GLOBAL_CAMERA, WRIST_CAMERA
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.collection import run_collect
from diffusion_framework.sim.world import run_expert_episode
from helpers_env import compose_collect, sim_world, task_config

# name -> (cases, demos) of Table I
PAPER = {"pick_small": (6, 60), "pick_big": (6, 120), "pick_big_v2": (12, 240), "which_cube": (10, 80)}
PICK = {"pick_small": "cube_small", "pick_big": "cube_large", "pick_big_v2": "cube_large"}


@pytest.mark.parametrize("name", PAPER)
def test_the_config_carries_the_papers_facts(name):
    cfg = task_config(name)
    cases, demos = PAPER[name]
    assert cfg.n_cases == cfg.paper.n_cases == cases and cfg.paper.n_demos == demos
    assert cfg.dataset_path == f"data/{name}.zarr" and cfg.sim.task == name


def settle(sim, seconds=0.5):
    sim.step_until(sim.time + seconds)


def put_on(sim, obj, receptacle, dxy=(0.0, 0.0)):
    """Stand `obj` on top of `receptacle` (offset `dxy`), by hand."""
    r = sim.object_pos(receptacle)
    top = r[2] + sim.object_spec(receptacle).half_height
    sim.set_object_pose(obj, (r[0] + dxy[0], r[1] + dxy[1], top + sim.object_spec(obj).half_height + 0.001))


@pytest.mark.parametrize("name", PICK)
def test_only_the_target_cube_alone_on_the_plate_succeeds(name):
    world = sim_world(name)
    world.reset(case=1, seed=0)
    sim, target = world.sim, PICK[name]
    assert not world.is_success()
    wrong = next(o.name for o in world.task.objects if o.kind == "box" and o.name != target)
    put_on(sim, wrong, "plate")
    settle(sim)
    assert not world.is_success()
    sim.set_object_pose(wrong, (0.12, 0.22))  # the distractor back off the plate ...
    put_on(sim, target, "plate")
    settle(sim)
    assert world.is_success()
    put_on(sim, wrong, "plate", dxy=(0.0, 0.045))  # ... but a distractor beside it on the plate fails it
    settle(sim)
    assert not world.is_success()


def test_which_cube_needs_each_cube_on_its_own_card():
    world = sim_world("which_cube")
    world.reset(case=2, seed=0)
    sim = world.sim
    assert not world.is_success()
    sizes = ("small", "medium", "large")
    for s in sizes:
        put_on(sim, f"cube_{s}", f"card_{s}")
    settle(sim)
    assert world.is_success()
    sim.set_object_pose("cube_medium", (0.12, 0.22))  # small and medium swapped
    put_on(sim, "cube_small", "card_medium")
    put_on(sim, "cube_medium", "card_small")
    settle(sim)
    assert not world.is_success()
    assert [world.task.step_done(sim, s) for s in world.task.steps] == [True, False, False]


@pytest.mark.parametrize("name", PAPER)
def test_the_task_composes_and_renders_both_cameras(name):
    world = sim_world(name, "task.image_size=[32,32]", render=True)
    world.reset(case=0, seed=0)
    for cam in (GLOBAL_CAMERA, WRIST_CAMERA):
        img = world.sim.render(cam)
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 0
    world.close()


@pytest.mark.parametrize("name", PAPER)
def test_collecting_with_injected_noise_saves_both_episodes(tmp_path, name):
    cfg = compose_collect([f"dataset_path={tmp_path / 'demo.zarr'}", "operator=alice", "progress=false",
                           f"task={name}", "n_episodes=2", "env.render=false", "teleop.noise_std_m=0.02"])
    summary = run_collect(cfg)
    assert summary.saved == 2 and summary.discarded_failed == 0
    with ReplayBuffer.open(cfg.dataset_path) as rb:
        assert rb.n_episodes == 2 and all(rb.episode_meta(i)["success"] is True for i in range(2))


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER)
def test_expert_success_rate(name):
    world = sim_world(name)
    n_cases = world.task.n_cases
    results = [run_expert_episode(world, case=i % n_cases, seed=1000 + i) for i in range(200)]
    ok = [r[0] for r in results]
    rate = sum(ok) / len(ok)
    assert rate >= 0.95, f"{name}: expert succeeded in {rate:.1%} of 200 episodes; failed seeds " \
        f"{[1000 + i for i, s in enumerate(ok) if not s]}"
    assert max(t for _, t in results) < world.task.time_limit_s
