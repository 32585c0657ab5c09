"""Recording: each control tick of an episode goes once to the sinks that want it.

A `Tick` is the time an action was commanded, the action (7,), and the robot state and camera
frames that were newest then (a late or stalled camera repeats its frame; the times still
increase). Two commands at the same instant make one tick, the later one (it is what the arm got):
a sink is told that the new tick replaces the last. When the episode ends, each sink is closed
with the episode's metadata, from its start and its end (kept), or None (discarded). `EpisodeWriter` appends the episode to a
replay buffer; evaluation adds a video writer (eval/recording.py).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from diffusion_framework.env.cameras.base import Frame
from diffusion_framework.env.robots.base import RobotState


@dataclass(frozen=True)
class Tick:
    timestamp: float
    state: RobotState
    frames: dict[str, Frame]
    action: np.ndarray


class TickSink(ABC):
    @abstractmethod
    def add(self, tick: Tick, replaces_last: bool) -> None:
        """One tick; `replaces_last`: it was commanded at the same instant as the previous one."""

    @abstractmethod
    def close(self, meta: dict | None) -> Any:
        """The episode ended: kept with `meta`, or discarded (None). Returns what the sink made."""


class EpisodeWriter(TickSink):
    """The ticks as one replay-buffer episode. Nothing touches the disk until `close(meta)`; the
    buffer's `add_episode` is the single crash-safe append, so an interrupted episode never appears."""

    def __init__(self, replay_buffer):
        self.replay_buffer = replay_buffer
        self._rows: list[Tick] = []

    def add(self, tick: Tick, replaces_last: bool) -> None:
        if replaces_last:
            self._rows[-1] = tick
        else:
            self._rows.append(tick)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The episode in the replay buffer's layout (contract keys, dtypes and shapes)."""
        if not self._rows:
            raise ValueError("EpisodeWriter: the episode has no steps")
        data = {
            "timestamp": np.array([r.timestamp for r in self._rows], np.float64),
            "robot_eef_pose": np.stack([r.state.eef_pose for r in self._rows]).astype(np.float32),
            "robot_gripper_pwm": np.array([[r.state.gripper_pwm] for r in self._rows], np.float32),
            "action": np.stack([r.action for r in self._rows]).astype(np.float32),
        }
        for name in self._rows[0].frames:
            data[name] = np.stack([r.frames[name].rgb for r in self._rows]).astype(np.uint8)
        return data

    def close(self, meta: dict | None) -> int | None:
        """The episode's index in the buffer, or None when discarded."""
        try:
            return None if meta is None else self.replay_buffer.add_episode(self.to_arrays(), meta)
        finally:
            self._rows = []
