"""The observations an env keeps: the last robot states and each camera's frames, timestamped.

A policy's observation window is built from them: the last n frames of the first camera set the times,
and the robot state and the other cameras' frames are the newest at or before each of those times.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

from diffusion_framework.env.cameras.base import Frame
from diffusion_framework.env.robots.base import RobotState


def newest_at_or_before(items, t: float):
    """The newest item whose timestamp is <= t (the oldest one if none is)."""
    best = items[0]
    for item in items:
        if item.timestamp <= t + 1e-9:
            best = item
        else:
            break
    return best


class ObservationHistory:
    """The last `length` robot states and, per camera, the last `length` distinct frames (a frame no newer
    than the one before is not kept again)."""

    def __init__(self, cameras: Sequence[str], length: int = 64):
        self.cameras = list(cameras)
        self.states: deque[RobotState] = deque(maxlen=length)
        self.frames: dict[str, deque[Frame]] = {name: deque(maxlen=length) for name in self.cameras}

    def clear(self) -> None:
        for history in (self.states, *self.frames.values()):
            history.clear()

    def add_state(self, state: RobotState) -> None:
        self.states.append(state)

    def newest_frame(self, camera: str) -> Frame | None:
        history = self.frames[camera]
        return history[-1] if history else None

    def add_frame(self, camera: str, frame: Frame) -> None:
        """Keep `frame` if it is newer than the camera's newest."""
        newest = self.newest_frame(camera)
        if newest is None or frame.timestamp > newest.timestamp:
            self.frames[camera].append(frame)

    @property
    def empty(self) -> bool:
        return not self.states

    @property
    def latest_state(self) -> RobotState:
        return self.states[-1]

    def reference_times(self, n_steps: int) -> np.ndarray:
        """The capture times of the first camera's last `n_steps` frames (the robot states' without a
        camera), the oldest repeated where there are fewer."""
        source = self.frames[self.cameras[0]] if self.cameras else self.states
        times = [x.timestamp for x in list(source)[-n_steps:]]
        return np.array([times[0]] * (n_steps - len(times)) + times, np.float64)

    def aligned(self, t: float) -> tuple[RobotState, dict[str, Frame]]:
        """The robot state and each camera's frame at (the newest at or before) time `t`."""
        return (newest_at_or_before(self.states, t),
                {name: newest_at_or_before(self.frames[name], t) for name in self.cameras})

    def window(self, n_steps: int) -> dict[str, np.ndarray]:
        """The last `n_steps` frames per camera, the robot state at each frame's capture time, and those times."""
        times = self.reference_times(n_steps)
        steps = [self.aligned(t) for t in times]
        obs = {name: np.stack([frames[name].rgb for _, frames in steps]) for name in self.cameras}
        obs["robot_eef_pose"] = np.stack([state.eef_pose for state, _ in steps]).astype(np.float32)
        obs["robot_gripper_pwm"] = np.array([[state.gripper_pwm] for state, _ in steps], np.float32)
        obs["timestamp"] = times
        return obs
