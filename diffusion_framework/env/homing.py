"""Homing: where the arm waits between episodes on hardware, and a slow straight path to get there."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diffusion_framework.common.rotation import matrix_to_rotvec, rotation_distance, rotvec_to_matrix
from diffusion_framework.data.contract import POSE_DIM, POSITION, ROTATION


@dataclass
class HomeConfig:
    """`env.home`: the TCP pose (x y z + rotation vector, robot base frame) the arm returns to before
    every episode and trial on hardware; None: no homing (the simulation resets instead)."""

    pose: tuple[float, ...] | None = None
    speed_m_s: float = 0.05
    speed_rad_s: float = 0.25
    tolerance_m: float = 0.005
    tolerance_rad: float = 0.05
    timeout_s: float = 10.0  # after the path: how long the arm may take to settle within tolerance

    def __post_init__(self):
        if self.pose is not None and (len(self.pose) != POSE_DIM or not np.all(np.isfinite(self.pose))):
            raise ValueError(f"env.home.pose: expected 6 finite numbers (x y z rx ry rz), got {self.pose}")
        if not (self.speed_m_s > 0 and self.speed_rad_s > 0):
            raise ValueError(f"env.home: speeds must be > 0, got {self.speed_m_s} m/s, {self.speed_rad_s} rad/s")

    def reached(self, pose: np.ndarray) -> bool:
        home = np.asarray(self.pose, float)
        return (float(np.linalg.norm(pose[POSITION] - home[POSITION])) <= self.tolerance_m
                and rotation_distance(pose[ROTATION], home[ROTATION]) <= self.tolerance_rad)


def pose_between(start: np.ndarray, goal: np.ndarray, s: float) -> np.ndarray:
    """The pose a fraction `s` of the way from `start` to `goal`: on the straight line, the rotation
    turning about one axis."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    r0 = rotvec_to_matrix(start[ROTATION])
    turn = matrix_to_rotvec(rotvec_to_matrix(goal[ROTATION]) @ r0.T)
    return np.concatenate([start[POSITION] + s * (goal[POSITION] - start[POSITION]),
                           matrix_to_rotvec(rotvec_to_matrix(s * turn) @ r0)])


def homing_path(start: np.ndarray, goal: np.ndarray, step_m: float, step_rad: float) -> list[np.ndarray]:
    """Poses from `start` (exclusive) to `goal` (inclusive) on a straight line, the rotation turning
    about one axis, no step longer than `step_m` metres or `step_rad` radians."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    turn = matrix_to_rotvec(rotvec_to_matrix(goal[ROTATION]) @ rotvec_to_matrix(start[ROTATION]).T)
    move = goal[POSITION] - start[POSITION]
    n = max(1, math.ceil(max(np.linalg.norm(move) / step_m, np.linalg.norm(turn) / step_rad)))
    return [pose_between(start, goal, s) for s in np.arange(1, n + 1) / n]
