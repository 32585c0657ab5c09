"""Basketball and RingToss (Table I): success predicates, and the compound/fixed scene objects
leaving the existing scenes' MJCF unchanged (what every task does is tested in test_sim_experts.py)."""
import hashlib

import pytest

from diffusion_framework.sim.scene import SceneSpec, build_scene_xml
from diffusion_framework.sim.tasks.ring_toss import BASE_TOP
from helpers_env import sim_world

# build_scene_xml of the existing tasks before compound and fixed objects were added
EXISTING_SCENE_MD5 = {"pick_place": "b932d56e840d3278463254152b243b9d",
                      "block_pick": "40dc937efe4fe7503f31eb57bd2446a2"}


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
