"""The size tasks of Table I (PickSmall, PickBig, PickBigV2, WhichCube): their success predicates
(what every task does is tested in test_sim_experts.py)."""
import pytest

from helpers_env import sim_world

PICK = {"pick_small": "cube_small", "pick_big": "cube_large", "pick_big_v2": "cube_large"}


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
