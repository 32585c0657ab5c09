"""Torch dataset of observation/action windows drawn from one or more replay buffers."""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from diffusion_framework.data.obs import check_obs_keys, convert_raw_obs, obs_specs
from diffusion_framework.data.replay_buffer import ReplayBuffer, is_image_key
from diffusion_framework.data.sampler import SequenceSampler

BufferSource = str | os.PathLike | ReplayBuffer
FILTER_KEYS = ("operator", "arranger", "case", "camera_setup", "task", "success")
ACTION_KEY = "action"


class DatasetConfigError(ValueError):
    """The dataset arguments do not fit the buffers (filters, split); a missing key is an ObsSpecError."""


def cap_episodes(chosen: list[int], max_episodes: int | None, seed: int) -> list[int]:
    """At most `max_episodes` of `chosen`, drawn by a seeded permutation: for one seed a smaller cap
    takes a subset of a larger one's episodes (demo-scaling runs share their demonstrations)."""
    if max_episodes is None or len(chosen) <= max_episodes:
        return list(chosen)
    if max_episodes < 1:
        raise DatasetConfigError(f"max_episodes must be >= 1 or null, got {max_episodes}")
    keep = np.random.default_rng([seed, 1]).permutation(len(chosen))[:max_episodes]
    return [chosen[i] for i in sorted(keep)]


def split_episodes(n: int, val_ratio: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split of episode positions 0..n-1 into (train, val), by episode.

    With val_ratio > 0 and n >= 2, val has at least one and train keeps at least one episode.
    """
    if not 0.0 <= val_ratio < 1.0:
        raise DatasetConfigError(f"val_ratio must be in [0, 1), got {val_ratio}")
    n_val = 0 if val_ratio == 0 or n < 2 else min(max(1, round(n * val_ratio)), n - 1)
    order = np.random.default_rng(seed).permutation(n)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def select_episodes(metas: Sequence[Mapping[str, Any]], filters: Mapping[str, Any] | None) -> list[int]:
    """Indices of episodes whose metadata match every filter (a value or a list of values)."""
    if not filters:
        return list(range(len(metas)))
    for key in filters:
        if key not in FILTER_KEYS and not any(key in m for m in metas):
            raise DatasetConfigError(f"unknown filter {key!r}: no episode has it; filter on {FILTER_KEYS} or an extra")
    wanted = {k: list(v) if isinstance(v, (Sequence, set)) and not isinstance(v, str) else [v]
              for k, v in filters.items()}
    return [i for i, m in enumerate(metas) if all(k in m and m[k] in vals for k, vals in wanted.items())]


class EpisodeDataset(torch.utils.data.Dataset):
    """Windows of `horizon` actions with the first `n_obs_steps` observations, RAW units.

    Item: {"obs": {<rgb name>: float32 (To,3,H,W) in [0,1], <low_dim name>: float32 (To,D)},
           "action": float32 (horizon, Da)}.
    Several buffers (a list of paths) form one multi-task set; the train/val split is seeded
    and made per buffer, by episode, after the metadata filters and the cap of `max_episodes`
    per buffer (`cap_episodes`).
    in_memory=True loads the needed keys of the selected episodes into RAM (fastest; see
    bench/dataloader.py); False keeps images on disk and reads each batch's frames from
    their chunk files (low-dim keys are always in RAM).
    image_dtype="uint8" returns images as uint8 (To,3,H,W) instead (4x fewer bytes through
    the DataLoader's worker queues); convert them with `obs.images_to_float` after transfer.
    """

    def __init__(self, dataset_path: BufferSource | Sequence[BufferSource], shape_meta: Mapping[str, Any],
                 horizon: int, n_obs_steps: int, n_action_steps: int, split: str = "train",
                 val_ratio: float = 0.0, seed: int = 42, filters: Mapping[str, Any] | None = None,
                 in_memory: bool = True, image_dtype: str = "float32", max_episodes: int | None = None) -> None:
        if split not in ("train", "val"):
            raise DatasetConfigError(f"split must be 'train' or 'val', got {split!r}")
        if image_dtype not in ("float32", "uint8"):
            raise DatasetConfigError(f"image_dtype must be 'float32' or 'uint8', got {image_dtype!r}")
        self.image_dtype = image_dtype
        self.shape_meta = shape_meta
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.split = split
        self._specs = obs_specs(shape_meta)
        obs_keys = [k for spec in self._specs.values() for k in spec["keys"]]
        sources = [dataset_path] if isinstance(dataset_path, (str, os.PathLike, ReplayBuffer)) else list(dataset_path)
        if not sources:
            raise DatasetConfigError("dataset_path is an empty list")
        self.buffers: list[ReplayBuffer] = []
        self.samplers: list[SequenceSampler] = []
        self._readers: list[dict[str, tuple[Any, int | None]]] = []
        self.skipped_episodes: list[tuple[str, int]] = []
        self.episodes: list[tuple[str, int]] = []
        self.split_ids: list[list[int]] = []  # per buffer: its episodes in this split, short ones included
        self.operators: set[str] = set()  # who teleoperated this split's episodes
        self.arrangers: set[str] = set()  # who arranged their scenes ("sim": the simulation, by seed)
        for source in sources:
            rb = source if isinstance(source, ReplayBuffer) else ReplayBuffer.open(source, mode="r")
            check_obs_keys(rb.keys(), [*obs_keys, ACTION_KEY], rb.name)  # so no window below lacks one
            metas = rb.episode_metas()
            chosen = cap_episodes(select_episodes(metas, filters), max_episodes, seed)
            train, val = split_episodes(len(chosen), val_ratio, seed)
            episodes = [chosen[j] for j in (train if split == "train" else val)]
            self.split_ids.append(episodes)
            self.operators.update(str(metas[e].get("operator", "unknown")) for e in episodes)
            self.arrangers.update(str(metas[e].get("arranger", "unknown")) for e in episodes)
            needed = sorted(set(obs_keys) | {ACTION_KEY})
            if rb.is_in_memory:
                data, local = rb, episodes
            elif in_memory:        # a compact copy of just the selected episodes
                data, local = rb.to_memory(needed, episodes=episodes), list(range(len(episodes)))
            else:                  # low-dim in RAM (tiny), images read from disk: same row numbers
                data, local = rb.to_memory([k for k in needed if not is_image_key(k)]), episodes
            self._readers.append({k: ((data if k in data else rb).reader(k), n_obs_steps if k in obs_keys else None)
                                  for k in needed})
            sampler = SequenceSampler(data.episode_ends, horizon, n_obs_steps, n_action_steps, local, name=rb.name)
            original = dict(zip(local, episodes))
            self.buffers.append(data)
            self.samplers.append(sampler)
            self.skipped_episodes += [(rb.name, original[e]) for e in sampler.skipped_episodes]
            self.episodes += [(rb.name, original[e]) for e in sampler.episodes]
        self._offsets = np.cumsum([0] + [len(s) for s in self.samplers])
        if split == "train" and len(self) == 0:
            raise DatasetConfigError(f"no training windows: filters {filters!r} and horizon {horizon} leave nothing "
                                     f"in {[b.name for b in self.buffers]}")

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def _locate(self, indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """(buffer number, window index inside that buffer's sampler) for each global index."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        bad = (idx < -len(self)) | (idx >= len(self))
        if bad.any():
            raise IndexError(f"index {int(idx[bad][0])} out of range for {len(self)} windows")
        idx %= max(len(self), 1)
        b = np.searchsorted(self._offsets, idx, side="right") - 1
        return b, idx - self._offsets[b]

    def __getitem__(self, idx: int) -> dict[str, Any]:
        return self.__getitems__([idx])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        """A batch of items, gathered and converted with one vectorised pass per key
        (torch's DataLoader calls this for each batch; its collate then stacks the items)."""
        buffers, local = self._locate(indices)
        items: list[dict[str, Any]] = [None] * len(local)  # type: ignore[list-item]
        for b in np.unique(buffers):
            where = np.flatnonzero(buffers == b)
            raw = self.samplers[b].sample(local[where], self._readers[b])
            obs = {k: torch.from_numpy(v) for k, v in convert_raw_obs(raw, self._specs, self.image_dtype).items()}
            action = torch.from_numpy(np.asarray(raw[ACTION_KEY], dtype=np.float32))
            for j, pos in enumerate(where):
                items[pos] = {"obs": {k: v[j] for k, v in obs.items()}, "action": action[j]}
        return items

    def low_dim_windows(self) -> dict[str, np.ndarray]:
        """Every training window without its images: {"action": (W, horizon, Da), <low_dim name>:
        (W, n_obs_steps, D)}, RAW float32. What the policy sees, padding included (fit the normalizer on it)."""
        names = [n for n, s in self._specs.items() if s["type"] == "low_dim"]
        specs = {n: self._specs[n] for n in names}
        keys = [ACTION_KEY, *(k for n in names for k in specs[n]["keys"])]
        parts: dict[str, list[np.ndarray]] = {k: [] for k in [ACTION_KEY, *names]}
        for sampler, readers in zip(self.samplers, self._readers):
            if len(sampler) == 0:
                continue
            raw = sampler.sample(np.arange(len(sampler)), {k: readers[k] for k in keys})
            parts[ACTION_KEY].append(np.asarray(raw[ACTION_KEY], dtype=np.float32))
            for name, value in convert_raw_obs(raw, specs).items():
                parts[name].append(value)
        return {k: np.concatenate(v) if v else np.zeros((0,), np.float32) for k, v in parts.items()}

    def _episode_rows(self, key: str) -> np.ndarray:
        """All rows of `key` over the selected (non-skipped) episodes of every buffer."""
        parts = []
        for rb, sampler in zip(self.buffers, self.samplers):
            read = rb.reader(key).read
            for ep in sampler.episodes:
                s = rb.episode_slice(ep)
                parts.append(np.asarray(read(s.start, s.stop)))
        if not parts:
            return np.zeros((0,), dtype=np.float32)
        return np.concatenate(parts)

    def get_all_actions(self) -> np.ndarray:
        """float32 (N, Da): every action of the selected episodes (fit the normalizer on these)."""
        return self._episode_rows(ACTION_KEY).astype(np.float32)

    def get_all_obs(self, name: str) -> np.ndarray:
        """float32 (N, D): a low_dim observation over the selected episodes."""
        spec = self._specs.get(name)
        if spec is None or spec["type"] != "low_dim":
            lowdim = [n for n, s in self._specs.items() if s["type"] == "low_dim"]
            raise DatasetConfigError(f"{name!r} is not a low_dim observation of shape_meta; low_dim ones: {lowdim}")
        return np.concatenate([self._episode_rows(k).astype(np.float32) for k in spec["keys"]], axis=-1)

    def get_all_states(self) -> np.ndarray:
        """float32 (N, Ds): the "state" observation (or the only low_dim one)."""
        lowdim = [n for n, s in self._specs.items() if s["type"] == "low_dim"]
        name = "state" if "state" in lowdim else (lowdim[0] if len(lowdim) == 1 else None)
        if name is None:
            raise DatasetConfigError(f"no 'state' observation in shape_meta (low_dim ones: {lowdim})")
        return self.get_all_obs(name)
