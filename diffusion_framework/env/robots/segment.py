"""The reference an adapter streams between two commands: a straight path from where the reference is
to the new target, the rotation turning about one axis, reaching the target at the command's time."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffusion_framework.common.rotation import matrix_to_rotvec, rotvec_to_matrix
from diffusion_framework.data.contract import POSITION, ROTATION
from diffusion_framework.env.homing import pose_between


@dataclass(frozen=True)
class Segment:
    """From `start` at `t0` to `end` at `t1` (poses x y z + rotation vector) at constant speed; it
    holds `end` after `t1`."""

    start: np.ndarray
    end: np.ndarray
    t0: float
    t1: float

    @classmethod
    def hold(cls, pose: np.ndarray, t: float) -> "Segment":
        return cls(pose, pose, t, t)

    def turn(self) -> np.ndarray:
        """The rotation from start to end, as one rotation vector."""
        return matrix_to_rotvec(rotvec_to_matrix(self.end[ROTATION]) @ rotvec_to_matrix(self.start[ROTATION]).T)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pose at `t`, and the linear and angular velocity (base frame) there."""
        if t >= self.t1:
            return self.end, np.zeros(3), np.zeros(3)
        span = self.t1 - self.t0
        pose = pose_between(self.start, self.end, max(0.0, (t - self.t0) / span))
        return pose, (self.end[POSITION] - self.start[POSITION]) / span, self.turn() / span

    def retarget(self, end: np.ndarray, now: float, at_time: float, max_m_s: float = np.inf,
                 max_rad_s: float = np.inf) -> "Segment":
        """A segment from this one's pose at `now` to `end` by `at_time`, or later where that would
        exceed the speed limits."""
        start = self.sample(now)[0]
        new = Segment(start, np.asarray(end, float), now, now)
        span = max(at_time - now, np.linalg.norm(new.end[POSITION] - start[POSITION]) / max_m_s,
                   np.linalg.norm(new.turn()) / max_rad_s)
        return Segment(start, new.end, now, now + span) if span > 0 else Segment.hold(new.end, now)
