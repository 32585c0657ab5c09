"""Fixed-length windows over episodes, padded by repeating the edge frames.

For an episode of length L the windows start at -pad_before ... L - horizon + pad_after,
with pad_before = n_obs_steps - 1 (the first action is predictable from the very first
frame) and pad_after = n_action_steps - 1 (the last steps still yield full chunks). A
window position p reads row clip(start + p, 0, L - 1) of its episode: padding is index
clipping. Windows are gathered a batch at a time: one vectorised index computation and
one `take` per key for the whole batch.
"""
from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Protocol

import numpy as np


class RowTaker(Protocol):
    def take(self, rows: np.ndarray) -> np.ndarray: ...


class SequenceSampler:
    """Index of every window of `horizon` steps in the chosen episodes of one buffer."""

    def __init__(self, episode_ends: np.ndarray, horizon: int, n_obs_steps: int, n_action_steps: int,
                 episodes: Sequence[int] | None = None, name: str = "buffer") -> None:
        if not 1 <= n_obs_steps <= horizon or not 1 <= n_action_steps <= horizon:
            raise ValueError(f"need 1 <= n_obs_steps ({n_obs_steps}) <= horizon ({horizon}) and "
                             f"1 <= n_action_steps ({n_action_steps}) <= horizon")
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.pad_before, self.pad_after = n_obs_steps - 1, n_action_steps - 1
        ends = np.asarray(episode_ends, dtype=np.int64)
        starts = np.concatenate([[0], ends[:-1]])
        episodes = range(len(ends)) if episodes is None else episodes
        rows, self.skipped_episodes = [], []
        for ep in episodes:
            length = int(ends[ep] - starts[ep])
            first, last = -self.pad_before, length - horizon + self.pad_after
            if last < first:
                self.skipped_episodes.append(int(ep))
                continue
            window_starts = np.arange(first, last + 1, dtype=np.int64)
            rows.append(np.stack([np.full_like(window_starts, ep), np.full_like(window_starts, starts[ep]),
                                  np.full_like(window_starts, length), window_starts], axis=1))
        skipped = set(self.skipped_episodes)
        self.episodes = [int(e) for e in episodes if e not in skipped]
        self._index = np.concatenate(rows) if rows else np.zeros((0, 4), dtype=np.int64)
        if self.skipped_episodes:
            warnings.warn(f"{name}: {len(self.skipped_episodes)} episode(s) too short for one window "
                          f"(need >= {self.min_episode_length} steps for horizon {horizon}, n_obs_steps "
                          f"{n_obs_steps}, n_action_steps {n_action_steps}) are skipped: {self.skipped_episodes}",
                          stacklevel=2)

    @property
    def min_episode_length(self) -> int:
        return max(1, self.horizon - self.pad_before - self.pad_after)

    def __len__(self) -> int:
        return len(self._index)

    def window(self, i: int) -> tuple[int, int]:
        """(episode index, window start relative to the episode; negative = padded)."""
        ep, _, _, start = self._index[i]
        return int(ep), int(start)

    def rows(self, indices: int | Sequence[int] | np.ndarray, n: int | None = None) -> np.ndarray:
        """Absolute buffer rows of the first `n` (default: horizon) positions of window(s):
        shape (n,) for one index, (B, n) for a sequence of them."""
        idx = np.asarray(indices, dtype=np.int64)
        _, ep_start, length, start = (self._index[idx][..., j, None] for j in range(4))
        n = self.horizon if n is None else n
        return ep_start + np.clip(start + np.arange(n), 0, length - 1)

    def sample(self, indices: int | Sequence[int] | np.ndarray,
               readers: Mapping[str, tuple[RowTaker, int | None]]) -> dict[str, np.ndarray]:
        """Window(s) of each key; readers maps key -> (reader with .take(rows), first n steps or None).
        One index gives (n, ...) arrays, a sequence of B indices (B, n, ...)."""
        return {key: reader.take(self.rows(indices, n)) for key, (reader, n) in readers.items()}
