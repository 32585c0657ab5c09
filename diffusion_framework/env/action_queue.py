"""Timestamped actions: keep those that can still be executed in time, count the rest, and queue the
kept ones until their send time."""
from __future__ import annotations

from collections import deque
from collections.abc import Iterator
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
        raise ValueError(f"submit_actions: actions must have shape (N, {ACTION_DIM}) (pose 6 + PWM), got {actions.shape}")
    if timestamps.shape != (actions.shape[0],):
        raise ValueError(f"submit_actions: timestamps must have shape ({actions.shape[0]},), got {timestamps.shape}")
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


@dataclass(frozen=True)
class QueuedAction:
    send_at: float  # when it is handed to the robot
    due: float  # when the arm should be at the target
    action: np.ndarray
    perturbation: np.ndarray | None  # (3,) metres added to the executed position (noise injection), or None


class ActionSchedule:
    """The actions handed over and not sent yet, in send order. A new chunk replaces them all
    (`replace`); `pop_due(now)` takes those whose send time has come."""

    def __init__(self) -> None:
        self._queue: deque[QueuedAction] = deque()

    def __len__(self) -> int:
        return len(self._queue)

    def replace(self, plan: ScheduledActions, now: float, lead_s: float, perturbations: np.ndarray | None) -> None:
        """Queue `plan`'s actions in place of the unsent ones, each handed to the robot `lead_s` before its
        due time (now, if that has passed); `perturbations` is indexed like the chunk `plan` came from."""
        self._queue = deque(
            QueuedAction(max(now, t - lead_s), float(t), action, None if perturbations is None else perturbations[i])
            for t, action, i in zip(plan.timestamps, plan.actions, plan.indices))

    def clear(self) -> int:
        """Drop the unsent actions; returns how many."""
        n = len(self._queue)
        self._queue.clear()
        return n

    def next_send_time(self) -> float:
        return self._queue[0].send_at if self._queue else float("inf")

    def pop_due(self, now: float) -> Iterator[QueuedAction]:
        """The queued actions whose send time is `now` or earlier, in order, each removed as it is taken."""
        while self._queue and self._queue[0].send_at <= now + 1e-9:
            yield self._queue.popleft()
