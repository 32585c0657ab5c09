"""Timestamped actions: keep those that can still be executed in time, count the rest."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diffusion_framework.data.contract import ACTION_DIM
from diffusion_framework.env.safety import is_finite_action

COUNT_KEYS = ("executed", "dropped_stale", "dropped_horizon", "rejected_nonfinite", "superseded")


@dataclass
class ActionCounts:
    """What became of the actions handed to the env: sent to the robot (`executed`); too late to be
    sent in time (`dropped_stale`); further ahead than the horizon; NaN/inf; or queued but replaced
    by a newer chunk (or cancelled at the end of the episode) before their send time (`superseded`)."""

    executed: int = 0
    dropped_stale: int = 0
    dropped_horizon: int = 0
    rejected_nonfinite: int = 0
    superseded: int = 0

    def add(self, other: "ActionCounts") -> None:
        for k in COUNT_KEYS:
            setattr(self, k, getattr(self, k) + getattr(other, k))

    def minus(self, other: "ActionCounts") -> "ActionCounts":
        return ActionCounts(**{k: getattr(self, k) - getattr(other, k) for k in COUNT_KEYS})

    def copy(self) -> "ActionCounts":
        return ActionCounts(**self.as_dict())

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in COUNT_KEYS}


@dataclass
class ScheduledActions:
    timestamps: np.ndarray  # (M,) ascending, unique
    actions: np.ndarray  # (M, ACTION_DIM)
    indices: np.ndarray  # (M,) the position of each kept action in the input
    counts: ActionCounts = field(default_factory=ActionCounts)


def schedule_actions(actions: np.ndarray, timestamps: np.ndarray, now: float, horizon_s: float,
                     latency_s: float = 0.0) -> ScheduledActions:
    """Filter and order a batch of timestamped actions.

    An action is stale when `timestamp - latency_s <= now` (its send time has passed: the arm,
    lagging its commands by `latency_s`, could no longer be there in time), beyond the horizon when
    `timestamp > now + horizon_s`, and non-finite when any value is NaN/inf (checked first). Of
    several actions for the same timestamp the last one wins; the others count as stale.
    """
    actions = np.asarray(actions, dtype=np.float64)
    timestamps = np.asarray(timestamps, dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] != ACTION_DIM:
        raise ValueError(f"exec_actions: actions must have shape (N, {ACTION_DIM}) (pose 6 + PWM), got {actions.shape}")
    if timestamps.shape != (actions.shape[0],):
        raise ValueError(f"exec_actions: timestamps must have shape ({actions.shape[0]},), got {timestamps.shape}")
    counts = ActionCounts()
    keep: dict[float, int] = {}
    for i, (a, t) in enumerate(zip(actions, timestamps)):
        if not is_finite_action(a) or not np.isfinite(t):
            counts.rejected_nonfinite += 1
        elif t - latency_s <= now + 1e-9:
            counts.dropped_stale += 1
        elif t > now + horizon_s + 1e-9:
            counts.dropped_horizon += 1
        else:
            if float(t) in keep:  # superseded by a later action for the same time
                counts.dropped_stale += 1
            keep[float(t)] = i
    ts = np.array(sorted(keep), dtype=np.float64)
    indices = np.array([keep[t] for t in ts], dtype=np.int64)
    acts = actions[indices] if len(ts) else np.zeros((0, ACTION_DIM))
    return ScheduledActions(ts, acts, indices, counts)
