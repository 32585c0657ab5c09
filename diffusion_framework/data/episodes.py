"""One episode of a replay buffer as the views (`view`, `video`) read it, and what it is called."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from diffusion_framework.data.contract import CAMERA_KEYS, POSE_DIM
from diffusion_framework.data.replay_buffer import ReplayBuffer

POSE_NAMES = ("x", "y", "z", "rx", "ry", "rz")  # a pose's 6 numbers (data/contract.py), then the gripper's PWM
ACTION_NAMES = (*POSE_NAMES, "gripper_pwm")
assert len(POSE_NAMES) == POSE_DIM


class EpisodeViewError(ValueError):
    """An episode that cannot be shown as asked (no cameras, a bad output path)."""


@dataclass(frozen=True)
class Episode:
    """Episode `index` (counted from 0, also when asked for from the end) of a buffer: its arrays and metadata."""

    index: int
    data: dict[str, np.ndarray]
    meta: dict[str, Any]


def read_episode(path: str | os.PathLike, index: int) -> Episode:
    """Episode `index` of the buffer at `path` (negative: from the end)."""
    with ReplayBuffer.open(path, mode="r") as rb:
        data, meta = rb.get_episode(index), rb.episode_meta(index)
        return Episode(index % rb.n_episodes, data, meta)


def cameras_of(episode: Episode, path: str | os.PathLike) -> list[str]:
    """The episode's camera keys (contract order), refusing an episode without any."""
    cameras = [k for k in CAMERA_KEYS if k in episode.data]
    if not cameras:
        raise EpisodeViewError(f"{path} episode {episode.index}: no camera keys {list(CAMERA_KEYS)} "
                               f"(it has {sorted(episode.data)})")
    return cameras


def success_label(meta: dict[str, Any]) -> str:
    """'success', 'failure' or 'success unknown' (hardware trials without a verdict, episodes without one)."""
    if "success" not in meta or meta.get("success_known") is False:
        return "success unknown"
    return "success" if meta["success"] else "failure"


def frame_rate(episode: Episode) -> float:
    """The episode's fps: its metadata's, else from its timestamps."""
    if "fps" in episode.meta:
        return float(episode.meta["fps"])
    steps = np.diff(episode.data["timestamp"])
    if not len(steps) or not np.median(steps) > 0:
        raise EpisodeViewError("the episode has no `fps` in its metadata and too few increasing timestamps to tell")
    return float(1.0 / np.median(steps))
