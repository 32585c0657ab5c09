"""An evaluation trial's action log, `actions.npz` beside its trial.json: each chunk the policy predicted,
when its actions were due and what the env did with them.

Written by the evaluation (eval/recording.py's `TrialRecorder`), read by `python -m diffusion_framework.data
view`. One npz (written atomically) of C chunks, the longest H actions long; NaN (False) pads shorter ones:

    obs_time     (C,) float64       env-clock time of the observation each chunk was predicted from
    action_time  (C, H) float64     when each action was due
    action       (C, H, 7) float32  the actions (data/contract.py's layout)
    queued       (C, H) bool        which of them the env queued to send (the others it dropped; logs
                                    written before December 2026 lack it)
    counts       (C, K) int64       what the env did with the chunk, counted as `count_keys` name them
    count_keys   (K,) str           the counts' names (env/action_queue.py's COUNT_KEYS)
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from diffusion_framework.common.atomic import write_atomically
from diffusion_framework.data.contract import ACTION_DIM

ACTION_LOG = "actions.npz"


@dataclass(frozen=True)
class LoggedChunk:
    """One chunk as the env got it: its `n` actions, their due times, which were queued, the env's counts."""

    obs_time: float
    action_time: np.ndarray  # (n,)
    action: np.ndarray  # (n, ACTION_DIM)
    queued: np.ndarray  # (n,) bool
    counts: tuple[int, ...]  # in the log's count_keys order


@dataclass(frozen=True)
class ActionLog:
    """The arrays of an `actions.npz` (the module docstring names them)."""

    obs_time: np.ndarray
    action_time: np.ndarray
    action: np.ndarray
    queued: np.ndarray | None  # None: a log from before it was recorded
    counts: np.ndarray
    count_keys: tuple[str, ...]

    @classmethod
    def of(cls, chunks: Sequence[LoggedChunk], count_keys: Sequence[str]) -> ActionLog:
        """The log of `chunks`, padded to the longest."""
        n, horizon = len(chunks), max((len(c.action) for c in chunks), default=0)
        action = np.full((n, horizon, ACTION_DIM), np.nan, np.float32)
        action_time = np.full((n, horizon), np.nan, np.float64)
        queued = np.zeros((n, horizon), bool)
        for i, c in enumerate(chunks):
            action[i, :len(c.action)] = c.action
            action_time[i, :len(c.action_time)] = c.action_time
            queued[i, :len(c.queued)] = c.queued
        return cls(np.array([c.obs_time for c in chunks], np.float64), action_time, action, queued,
                   np.array([c.counts for c in chunks], np.int64).reshape(n, len(count_keys)), tuple(count_keys))

    def write(self, record_dir: str | os.PathLike) -> str:
        """`<record_dir>/actions.npz`, atomically; returns its path."""
        arrays = {"obs_time": self.obs_time, "action_time": self.action_time, "action": self.action,
                  **({"queued": self.queued} if self.queued is not None else {}),
                  "counts": self.counts, "count_keys": np.array(self.count_keys)}
        return write_atomically(os.path.join(record_dir, ACTION_LOG), lambda f: np.savez(f, **arrays))

    @classmethod
    def read(cls, path: str | os.PathLike) -> ActionLog:
        """The log in the npz file `path`."""
        with np.load(path) as log:
            return cls(log["obs_time"], log["action_time"], log["action"],
                       log["queued"] if "queued" in log.files else None, log["counts"],
                       tuple(str(k) for k in log["count_keys"]))
