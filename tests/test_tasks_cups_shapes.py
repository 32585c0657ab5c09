"""CupStack and ShapeDistinguish (Table I): success predicates, and the hidden spare cards
(what every task does is tested in test_sim_experts.py)."""
import mujoco
import numpy as np

from diffusion_framework.sim.tasks.shape_distinguish import CARDS, MATCH
from helpers_env import sim_world


def settle(sim, seconds=0.5):
    mujoco.mj_forward(sim.model, sim.data)
    sim.step_until(sim.time + seconds)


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
    match = MATCH[task.shown_shape()]
    wrong = next(f for f in MATCH.values() if f != match)
    assert not world.is_success()
    put_on_plate(sim, wrong)
    assert not world.is_success()
    put_on_plate(sim, match, offset=(0.0, -0.035))
    assert not world.is_success()  # the wrong shape is still on the plate
    sim.set_object_pose(wrong, (-0.12, 0.22))
    put_on_plate(sim, match)
    assert world.is_success()


def test_shape_distinguish_judges_by_the_cases_card_when_the_plate_is_pushed_off_the_spare_cards():
    world = sim_world("shape_distinguish")
    world.reset(0, seed=0)
    task, sim = world.task, world.sim
    match = MATCH[task.shown_shape()]
    sim.set_object_pose("plate", (0.05, -0.2, sim.object_spec("plate").half_height), 0.0)  # both spares show now
    settle(sim)
    assert not world.is_success()
    put_on_plate(sim, match)
    assert world.is_success()


def test_cases_show_different_cards_and_the_spare_cards_stay_hidden():
    world = sim_world("shape_distinguish", "task.image_size=[32,32]", render=True)
    task, sim = world.task, world.sim
    shown = []
    for case in range(task.n_cases):
        world.reset(case, seed=0)
        shown.append(task.shown_shape())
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
