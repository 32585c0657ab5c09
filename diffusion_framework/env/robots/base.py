"""Robot interface: end-effector pose control plus a PWM-driven gripper (a hobby-servo style signal)."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RobotState:
    timestamp: float
    eef_pose: np.ndarray  # (6,) x y z ox oy oz (rotation vector)
    gripper_pwm: float


@dataclass
class GripperPWM:
    """Linear map between a servo pulse width (microseconds) and how far the gripper is closed."""

    open_us: float = 1000.0
    closed_us: float = 2000.0

    def __post_init__(self):
        if self.open_us == self.closed_us:
            raise ValueError(f"gripper PWM: open_us and closed_us must differ, both are {self.open_us}")

    @property
    def low(self) -> float:
        return min(self.open_us, self.closed_us)

    @property
    def high(self) -> float:
        return max(self.open_us, self.closed_us)

    def to_closure(self, pwm: float) -> float:
        """PWM -> 0 (open) .. 1 (closed), clipped."""
        return float(np.clip((pwm - self.open_us) / (self.closed_us - self.open_us), 0.0, 1.0))

    def from_closure(self, closure: float) -> float:
        return float(self.open_us + np.clip(closure, 0.0, 1.0) * (self.closed_us - self.open_us))


class Robot(ABC):
    """What the env needs from an arm. Real arms implement this over their SDK (one adapter file)."""

    pwm: GripperPWM

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def get_state(self) -> RobotState: ...

    @abstractmethod
    def command(self, target_pose: np.ndarray, gripper_pwm: float, at_time: float) -> None:
        """Reach absolute `target_pose` (6,) with the gripper at `gripper_pwm` by time `at_time`."""

    @abstractmethod
    def stop(self) -> None:
        """Hold still where the arm is now (called on every error)."""

    @abstractmethod
    def close(self) -> None: ...


def finite_command(target_pose, gripper_pwm) -> tuple[np.ndarray, float]:
    """`command`'s arguments as a float64 (6,) pose and a float, or ValueError if either is non-finite
    or the pose is not (6,): an adapter never hands its arm NaN or inf."""
    pose, pwm = np.array(target_pose, np.float64).reshape(-1), float(gripper_pwm)
    if pose.shape != (6,) or not (np.all(np.isfinite(pose)) and np.isfinite(pwm)):
        raise ValueError(f"robot command refused: target_pose {pose.tolist()} (need 6 finite numbers), "
                         f"gripper_pwm {pwm}")
    return pose, pwm
