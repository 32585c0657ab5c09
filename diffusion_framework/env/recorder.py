"""Collects one episode tick by tick and appends it to the replay buffer in one piece."""
from __future__ import annotations

import numpy as np

from diffusion_framework.env.cameras.base import Frame
from diffusion_framework.env.robots.base import RobotState


class EpisodeRecorder:
    """Per control tick: the time an action was commanded, the action (7,), and the camera frames and
    robot state that were newest then (a late or stalled camera repeats its frame; the times still
    increase). Two commands at the same instant keep one row, the later one (it is what the arm got).

    Nothing touches the disk until `save`; the buffer's `add_episode` is the single crash-safe append,
    so an interrupted episode simply never appears.
    """

    def __init__(self):
        self._rows: list[tuple[float, RobotState, dict[str, Frame], np.ndarray]] = []
        self.meta: dict | None = None

    @property
    def active(self) -> bool:
        return self.meta is not None

    def __len__(self) -> int:
        return len(self._rows)

    def start(self, meta: dict) -> None:
        self._rows = []
        self.meta = dict(meta)

    def add(self, timestamp: float, state: RobotState, frames: dict[str, Frame], action: np.ndarray) -> None:
        if not self.active:
            raise RuntimeError("EpisodeRecorder.add before start(meta)")
        row = (float(timestamp), state, frames, np.asarray(action, np.float32).copy())
        if self._rows and row[0] <= self._rows[-1][0]:
            self._rows[-1] = row
        else:
            self._rows.append(row)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The episode in the replay buffer's layout (contract keys, dtypes and shapes)."""
        if not self._rows:
            raise ValueError("EpisodeRecorder: the episode has no steps")
        data = {
            "timestamp": np.array([r[0] for r in self._rows], np.float64),
            "robot_eef_pose": np.stack([r[1].eef_pose for r in self._rows]).astype(np.float32),
            "robot_gripper_pwm": np.array([[r[1].gripper_pwm] for r in self._rows], np.float32),
            "action": np.stack([r[3] for r in self._rows]).astype(np.float32),
        }
        for name in self._rows[0][2]:
            data[name] = np.stack([r[2][name].rgb for r in self._rows]).astype(np.uint8)
        return data

    def save(self, replay_buffer, extra_meta: dict | None = None) -> int:
        index = replay_buffer.add_episode(self.to_arrays(), {**self.meta, **(extra_meta or {})})
        self.discard()
        return index

    def discard(self) -> None:
        self._rows = []
        self.meta = None
