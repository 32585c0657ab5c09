"""The Robot contract as a check any adapter can run: `check_robot_contract(robot, clock)`.

`clock` is the adapter's time (a `diffusion_framework.common.clock.Clock`: `WallClock()` for hardware,
whose `sleep_until` just waits). On a real arm it moves the TCP `step_m` (+x, then back) and the
gripper: run it with the arm clear of everything, e.g. from a test of your own:

    from diffusion_framework.common.clock import WallClock
    from diffusion_framework.env.robots.conformance import check_robot_contract
    check_robot_contract(MyArm(host="10.0.0.2", ...), WallClock())
"""
from __future__ import annotations

import numpy as np

from diffusion_framework.common.clock import Clock
from diffusion_framework.common.rotation import rotation_distance
from diffusion_framework.data.contract import POSITION, ROTATION
from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise AssertionError(f"Robot contract: {message}")


def _checked_state(robot: Robot, clock: Clock) -> RobotState:
    state = robot.get_state()
    pose = state.eef_pose
    _require(isinstance(pose, np.ndarray) and pose.shape == (6,) and pose.dtype == np.float64,
             f"get_state().eef_pose must be a float64 (6,) array, got {type(pose).__name__} "
             f"{getattr(pose, 'shape', None)} {getattr(pose, 'dtype', None)}")
    _require(bool(np.all(np.isfinite(pose))) and np.isfinite(state.gripper_pwm), f"non-finite state {state}")
    _require(robot.pwm.low - 1e-6 <= state.gripper_pwm <= robot.pwm.high + 1e-6,
             f"gripper_pwm {state.gripper_pwm} outside the gripper's range [{robot.pwm.low}, {robot.pwm.high}]")
    _require(abs(state.timestamp - clock.now()) < 0.5,
             f"timestamp {state.timestamp} is not on the adapter's clock (now {clock.now()})")
    return state


def _near(state: RobotState, target: np.ndarray, tolerance_m: float, tolerance_rad: float) -> bool:
    return (float(np.linalg.norm(state.eef_pose[POSITION] - target[POSITION])) <= tolerance_m
            and rotation_distance(state.eef_pose[ROTATION], target[ROTATION]) <= tolerance_rad)


def _check_motion(robot: Robot, clock: Clock, step_m: float, move_s: float, tolerance_m: float,
                  tolerance_rad: float) -> None:
    """A command is reached by its at_time; a non-finite one is refused; stop() holds mid-move."""
    start = _checked_state(robot, clock).eef_pose
    target = start + np.r_[step_m, 0.0, 0.0, 0.0, 0.0, 0.0]
    at = clock.now() + move_s
    robot.command(target, robot.pwm.closed_us, at)
    clock.sleep_until(at)
    reached = _checked_state(robot, clock)
    _require(_near(reached, target, tolerance_m, tolerance_rad),
             f"command({np.round(target, 4).tolist()}, at_time=now+{move_s}) not reached by at_time: at "
             f"{np.round(reached.eef_pose, 4).tolist()}")
    for bad in (np.r_[target[:5], np.nan], np.r_[target[:5], np.inf]):
        try:
            robot.command(bad, robot.pwm.open_us, clock.now() + move_s)
        except ValueError:
            pass
        else:
            raise AssertionError(f"Robot contract: command({bad.tolist()}) must raise ValueError")
    robot.command(start, robot.pwm.open_us, clock.now() + move_s)
    clock.sleep_until(clock.now() + move_s / 2)
    robot.stop()
    held = _checked_state(robot, clock)
    clock.sleep_until(clock.now() + move_s)
    _require(_near(_checked_state(robot, clock), held.eef_pose, tolerance_m, tolerance_rad),
             "stop() must hold the arm where it is")


def check_robot_contract(robot: Robot, clock: Clock, *, step_m: float = 0.02, move_s: float = 0.3,
                         tolerance_m: float = 0.003, tolerance_rad: float = 0.01) -> None:
    """Raise AssertionError naming the first rule `robot` breaks: a GripperPWM `pwm`; connect() twice
    is fine; get_state() a finite float64 (6,) pose, a PWM in range, timestamps on `clock` that
    increase; command() reached by its at_time within the tolerances, non-finite ones refused
    (ValueError); stop() holds; close() after stop()."""
    _require(isinstance(getattr(robot, "pwm", None), GripperPWM), "the adapter needs a GripperPWM `pwm` attribute")
    robot.connect()
    robot.connect()  # idempotent: the env may connect an adapter that is connected already
    first = _checked_state(robot, clock)
    clock.sleep_until(clock.now() + 0.05)
    _require(_checked_state(robot, clock).timestamp > first.timestamp, "get_state() timestamps must increase")
    _check_motion(robot, clock, step_m, move_s, tolerance_m, tolerance_rad)
    robot.stop()
    robot.close()
