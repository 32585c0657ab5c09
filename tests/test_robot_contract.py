"""Every adapter we ship passes the Robot contract (diffusion_framework.env.robots.conformance): the test
FakeArm, the simulated arm, and the UR adapter on its faked RTDE."""
import pytest

from diffusion_framework.common.clock import SimClock, WallClock
from diffusion_framework.env.robots.conformance import check_robot_contract
from helpers_devices import FakeURArm
from helpers_env import FakeArm, ManualTime, sim_world
from test_ur_robot import ur  # noqa: F401 - the fixture building the UR adapter on its fakes


def fake_arm():
    t = ManualTime()
    return FakeArm(t), SimClock(t.now, t.advance_to)


def sim_arm():
    from diffusion_framework.env.robots.sim_robot import SimRobot

    world = sim_world("pick_place")
    world.reset(0, seed=0)
    robot = SimRobot(world.sim)
    return robot, SimClock(lambda: world.sim.time, robot.step_until)


@pytest.mark.parametrize("make", [fake_arm, sim_arm], ids=["FakeArm", "SimRobot"])
def test_the_adapter_keeps_the_robot_contract(make):
    check_robot_contract(*make())


def test_the_ur_adapter_keeps_the_contract(ur):  # noqa: F811
    check_robot_contract(ur(FakeURArm()), WallClock())


def test_a_broken_adapter_is_named_by_the_contract():
    robot, clock = fake_arm()
    robot.command = lambda *a: None  # never moves
    with pytest.raises(AssertionError, match="not reached by at_time"):
        check_robot_contract(robot, clock)
