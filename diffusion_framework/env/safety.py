"""Safety on every path to a robot: finite checks, a workspace box, a speed limit per control step."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffusion_framework.common.rotation import limit_rotation_step
from diffusion_framework.data.contract import POSITION, ROTATION


class UnsafeActionError(RuntimeError):
    """Too many non-finite actions in one episode, or a non-finite robot state."""


@dataclass
class SafetyLimits:
    """`workspace_low/high`: TCP box (m). `max_translation_per_step` (m) and `max_rotation_per_step`
    (rad) bound how far one control step's target may lie from the previous target.
    `max_nonfinite_per_episode`: non-finite actions are rejected (the arm holds) and counted; one
    more than this many in an episode raises UnsafeActionError (0 = raise on the first)."""

    workspace_low: tuple[float, float, float] = (-0.3, -0.35, 0.01)
    workspace_high: tuple[float, float, float] = (0.3, 0.35, 0.4)
    max_translation_per_step: float = 0.05
    max_rotation_per_step: float = 0.3
    max_nonfinite_per_episode: int = 10

    def __post_init__(self):
        low, high = np.asarray(self.workspace_low), np.asarray(self.workspace_high)
        if low.shape != (3,) or high.shape != (3,) or not np.all(low < high):
            raise ValueError(f"safety workspace: need 3 values each with low < high, got {self.workspace_low} "
                             f"and {self.workspace_high}")
        if self.max_translation_per_step <= 0 or self.max_rotation_per_step <= 0:
            raise ValueError("safety: max_translation_per_step and max_rotation_per_step must be > 0")


def is_finite_action(action: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(action)))


def clamp_target(target_pose: np.ndarray, previous_target: np.ndarray, limits: SafetyLimits) -> np.ndarray:
    """Limit the step from `previous_target`, then clip the position into the workspace box."""
    target_pose = np.asarray(target_pose, float)
    previous_target = np.asarray(previous_target, float)
    delta = target_pose[POSITION] - previous_target[POSITION]
    dist = float(np.linalg.norm(delta))
    pos = target_pose[POSITION] if dist <= limits.max_translation_per_step else \
        previous_target[POSITION] + delta * (limits.max_translation_per_step / dist)
    pos = np.clip(pos, limits.workspace_low, limits.workspace_high)
    rot = limit_rotation_step(previous_target[ROTATION], target_pose[ROTATION], limits.max_rotation_per_step)
    return np.concatenate([pos, rot])


def clamp_pwm(pwm: float, low: float, high: float) -> float:
    return float(np.clip(pwm, low, high))
