"""Teleoperation interface and the clutch logic shared by absolute-pose devices.

A device is read once per control tick: `read(robot_state) -> TeleopCommand`. A `target_pose` of
None means the clutch is engaged: the arm holds still while the operator repositions the device
(the paper's "B" button on the VR controller). Events are edge-triggered, reported once.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from diffusion_framework.common.rotation import matrix_to_rotvec, rotvec_to_matrix
from diffusion_framework.data.contract import POSITION, ROTATION
from diffusion_framework.env.robots.base import RobotState
from diffusion_framework.env.safety import SafetyLimits, clamp_target


class TeleopEvent(str, Enum):
    START = "start"  # begin recording an episode
    SAVE = "save"  # end it and keep it
    DISCARD = "discard"  # end it and throw it away
    QUIT = "quit"  # stop collecting
    SUCCESS = "success"  # mark the episode in flight as a success


@dataclass(frozen=True)
class TeleopCommand:
    target_pose: np.ndarray | None  # (6,) absolute eef target, None = clutch engaged (hold)
    gripper_pwm: float
    events: frozenset[TeleopEvent] = field(default_factory=frozenset)
    # (3,) m added to the executed position only; the recorded action stays target_pose (noise injection)
    perturbation: np.ndarray | None = None


class Teleop(ABC):
    """A device the env reads once per tick. Built by `make_teleop` from a teleop config's `_target_` as
    `cls(pwm=, control_period=, **config)`, plus `world=` when `reads_sim_world` (the scripted expert).
    `discard_failed`: collection drops episodes that fail the task's success predicate; `realtime`: the
    simulation is paced at wall speed for a person."""

    reads_sim_world = False
    discard_failed = False
    realtime = False

    def help(self) -> str | None:
        """Instructions for the operator, printed before collection; None: nothing to say."""
        return None

    def start(self) -> None:
        """Open the device."""

    def reset(self, seed: int | None = None) -> None:
        """Called before each episode (the robot is at home)."""

    @abstractmethod
    def read(self, robot_state: RobotState) -> TeleopCommand: ...

    def stop(self) -> None:
        """Release the device."""

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()


class ClutchedPoseMapper:
    """Maps an absolute 6-DoF device pose stream (VR controller, SpaceMouse integrator) to robot targets.

    While the clutch is held it returns None. When it is released (and on the first sample) it
    re-anchors: the robot's target then moves by the device's motion since the anchor,
    `target = robot_anchor + scale * R (device - device_anchor)` in position and
    `R_target = R_delta @ R_robot_anchor` in orientation, with `R_delta` the device's rotation since
    the anchor expressed in the robot's base frame, so the operator can reposition the device without
    moving the arm. `device_to_base` (3x3, default identity) rotates device-frame vectors into the
    robot's base frame. `max_step_m` / `max_step_rad` (None: unlimited) bound how far one update's
    target moves from the previous one; the target then catches up over the next updates.
    """

    def __init__(self, translation_scale: float = 1.0, device_to_base=None, max_step_m: float | None = None,
                 max_step_rad: float | None = None):
        self.translation_scale = translation_scale
        self.device_to_base = np.eye(3) if device_to_base is None else np.asarray(device_to_base, float)
        self.limits = None if max_step_m is None and max_step_rad is None else SafetyLimits(
            workspace_low=(-np.inf,) * 3, workspace_high=(np.inf,) * 3,
            max_translation_per_step=np.inf if max_step_m is None else max_step_m,
            max_rotation_per_step=np.inf if max_step_rad is None else max_step_rad)
        self._anchor: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._last: np.ndarray | None = None

    def update(self, device_pose: np.ndarray | None, clutch: bool, robot_target: np.ndarray) -> np.ndarray | None:
        """The target for this device pose (None while `clutch`; `device_pose` may then be None)."""
        if clutch:
            self._anchor = None
            return None
        device_pose = np.asarray(device_pose, float)
        d_pos = self.device_to_base @ device_pose[POSITION]
        d_rot = self.device_to_base @ rotvec_to_matrix(device_pose[ROTATION])
        if self._anchor is None:
            robot_target = np.asarray(robot_target, float)
            self._anchor = (d_pos, d_rot, robot_target[POSITION].copy(), rotvec_to_matrix(robot_target[ROTATION]))
            self._last = robot_target.copy()
        a_pos, a_rot, r_pos, r_rot = self._anchor
        pos = r_pos + self.translation_scale * (d_pos - a_pos)
        target = np.concatenate([pos, matrix_to_rotvec(d_rot @ a_rot.T @ r_rot)])
        if self.limits is not None:
            target = clamp_target(target, self._last, self.limits)
        self._last = target
        return target.copy()
