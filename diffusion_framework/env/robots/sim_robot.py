"""The simulated arm: drives the mocap end-effector target and the finger actuators of a Simulation."""
from __future__ import annotations

import numpy as np

from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState
from diffusion_framework.sim.scene import FINGER_TRAVEL
from diffusion_framework.sim.simulation import Simulation


class SimRobot(Robot):
    """Targets are interpolated linearly from the current target to the new one by `at_time`, like a
    real controller's trajectory interpolation. The reported PWM is read back from the finger position
    (so a held object shows as a PWM short of fully closed)."""

    def __init__(self, sim: Simulation, pwm: GripperPWM | None = None):
        self.sim = sim
        self.pwm = pwm or GripperPWM()
        self.connected = False

    def connect(self) -> None:
        self.connected = True

    def get_state(self) -> RobotState:
        pos, rotvec = self.sim.eef_pose()
        closure = 1.0 - self.sim.finger_opening() / FINGER_TRAVEL
        return RobotState(self.sim.time, np.concatenate([pos, rotvec]), self.pwm.from_closure(closure))

    def command(self, target_pose: np.ndarray, gripper_pwm: float, at_time: float) -> None:
        target_pose = np.asarray(target_pose, float)
        self.sim.set_eef_target(target_pose[:3], target_pose[3:6], at_time)
        self.sim.set_finger_opening((1.0 - self.pwm.to_closure(gripper_pwm)) * FINGER_TRAVEL)

    def stop(self) -> None:
        self.sim.hold()

    def close(self) -> None:
        self.connected = False
