"""robot=ur on ur-rtde's interfaces faked at their API (helpers_devices.fake_rtde): servoL streamed to
reach each target at its at_time, non-finite commands refused, errors stop the arm, one-line errors."""
import time

import numpy as np
import pytest
from hydra.utils import instantiate

from diffusion_framework.configs import compose_config
from helpers_devices import FakeURArm, fake_rtde


@pytest.fixture
def ur(monkeypatch):
    """`make(arm, **overrides)`: a URRobot from conf/robot/ur.yaml (host 10.0.0.9, 125 Hz) on `arm`'s fakes."""
    import rtde_control
    import rtde_io
    import rtde_receive

    made = []

    def make(arm: FakeURArm, *overrides: str):
        control, receive, io = fake_rtde(arm)
        monkeypatch.setattr(rtde_control, "RTDEControlInterface", control)
        monkeypatch.setattr(rtde_receive, "RTDEReceiveInterface", receive)
        monkeypatch.setattr(rtde_io, "RTDEIOInterface", io)
        cfg = compose_config("collect", ["operator=t", "env=real", "robot@env.robot=ur", "env.robot.host=10.0.0.9",
                                         "env.robot.servo_hz=125", *overrides])
        robot = instantiate(cfg.env.robot, _convert_="object")
        made.append(robot)
        return robot

    yield make
    for robot in made:
        robot.close()


def test_targets_are_streamed_to_be_reached_at_their_time(ur):
    arm = FakeURArm(pose=(0.1, 0.0, 0.3, 3.0, 0.0, 0.0))
    robot = ur(arm)
    robot.connect()
    start = robot.get_state().eef_pose
    target = start + [0.04, -0.02, 0.0, 0.0, 0.0, 0.0]
    sent = time.time()
    at = sent + 0.4
    robot.command(target, 1500.0, at)
    time.sleep(0.2)
    halfway = robot.get_state().eef_pose
    assert 0.3 < (halfway[0] - start[0]) / 0.04 < 0.7  # interpolated, not a jump
    time.sleep(max(0.0, at - time.time()) + 0.02)
    np.testing.assert_allclose(robot.get_state().eef_pose, target, atol=1e-3)
    x, t = np.array(arm.servo_poses)[:, 0], np.array(arm.servo_times)
    on_path = start[0] + 0.04 * np.clip((t - sent) / (at - sent), 0.0, 1.0)  # the segment, linear in time
    # each servoL pose is where the segment is when it is sent (within 20 ms of the call, which a loaded
    # machine may delay): interpolated, never a jump toward the target (up to 0.04 m off) ...
    assert np.abs(x - on_path).max() < 0.04 / 0.4 * 0.02, np.abs(x - on_path).max()
    assert np.median(np.diff(t)) < 2 / 125  # ... and streamed at the arm's rate
    assert robot.get_state().gripper_pwm == 1500.0


def test_non_finite_commands_are_refused_and_stop_the_arm(ur):
    arm = FakeURArm()
    robot = ur(arm)
    robot.connect()
    for bad in ([np.nan, 0, 0.3, 0, 0, 0], [0.1, 0, np.inf, 0, 0, 0]):
        with pytest.raises(ValueError, match="robot command refused"):
            robot.command(bad, 1000.0, time.time() + 0.1)
    with pytest.raises(ValueError, match="robot command refused"):
        robot.command(arm.pose(), float("nan"), time.time() + 0.1)
    assert arm.servo_stops == 3 and all(np.all(np.isfinite(p)) for p in arm.servo_poses)


def test_a_servo_error_stops_the_arm_and_is_raised_by_the_next_call(ur):
    arm = FakeURArm()
    robot = ur(arm)
    robot.connect()
    robot.command(arm.pose() + [0.01, 0, 0, 0, 0, 0], 1000.0, time.time() + 0.1)
    arm.fail_servo = True
    time.sleep(0.1)
    assert arm.servo_stops >= 1
    with pytest.raises(RuntimeError, match="robot=ur at 10.0.0.9: RTDE control script is not running"):
        robot.command(arm.pose(), 1000.0, time.time() + 0.1)


def test_the_gripper_drives_an_analog_output(ur):
    arm = FakeURArm()
    robot = ur(arm, "env.robot.gripper_analog_out=1")
    robot.connect()
    robot.command(arm.pose(), 2000.0, time.time() + 0.1)
    robot.command(arm.pose(), 5000.0, time.time() + 0.1)  # clamped into the gripper's range
    assert arm.analog_out == {1: 1.0} and robot.get_state().gripper_pwm == 2000.0


def test_a_connection_failure_is_one_line_naming_the_ip(ur):
    robot = ur(FakeURArm(reachable=False))
    with pytest.raises(ConnectionError) as err:
        robot.connect()
    assert "10.0.0.9" in str(err.value) and "\n" not in str(err.value) and err.value.__cause__ is None
