"""Crash-safe episode storage: a zarr 3 group of time-concatenated arrays.

Layout (compatible with Diffusion Policy's real-robot buffers)::

    <name>.zarr/
      zarr.json                   attributes["diffusion_framework"] = format + settings
      data/<key>                  (N, ...) arrays concatenated over all episodes
      meta/episode_ends           (E,) int64, exclusive end row of each episode
      meta/zarr.json              attributes["episodes"] = per-episode metadata, a list

Crash safety. zarr 3's LocalStore writes every file (chunks and zarr.json) to a temporary
name and renames it into place, so each single file is always either old or new. On top
of that, an append goes

  1. data arrays: resize to the new capacity (rows past the committed end are free to
     reuse) and write the episode's rows,
  2. metadata list with the new entry (harmless while episode_ends does not point to it),
  3. COMMIT: episode_ends grows by one and its new element is written.

`open` trusts only the longest prefix of episode_ends that is strictly increasing, fits
inside every data array and has a metadata entry; every element past it is zero (an
append writes a slot only at commit time, a drop zeroes the slot before shrinking), so a
SIGKILL at any moment loses at most the episode being written. The committed length lives
in episode_ends alone; array shapes are capacity. The next append overwrites (and trims)
whatever an interrupted one left behind. One writer at a time: mode "a" flocks the directory.
Power loss is not covered: zarr does not fsync.
"""
from __future__ import annotations

import fcntl
import json
import math
import os
import shutil
import uuid
from collections.abc import Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from numbers import Integral, Real
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from tqdm.auto import tqdm

from diffusion_framework.data.codecs import ChunkReader, NumpyReader, describe_codecs, image_encoding, lowdim_encoding
from diffusion_framework.data.contract import ACTION_DIM, POSE_DIM

FORMAT_NAME = "diffusion_framework.replay_buffer"
FORMAT_VERSION = 1

# Known keys: dtype and trailing shape (the contract in DESIGN.md). Keys starting with
# IMAGE_PREFIX are RGB frames; any other key is free, typed by its first episode.
KNOWN_KEYS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "timestamp": (np.dtype(np.float64), ()),
    "robot_eef_pose": (np.dtype(np.float32), (POSE_DIM,)),
    "robot_gripper_pwm": (np.dtype(np.float32), (1,)),
    "action": (np.dtype(np.float32), (ACTION_DIM,)),
}
IMAGE_PREFIX = "camera_"
REQUIRED_META: dict[str, type] = {
    "operator": str, "task": str, "case": int, "camera_setup": str,
    "start_time": float, "fps": float, "success": bool,
}


class ReplayBufferError(ValueError):
    """Base class of replay-buffer errors (bad input or a damaged buffer)."""


class ReplayBufferNotFoundError(ReplayBufferError, FileNotFoundError):
    """The path does not exist."""


class NotAReplayBufferError(ReplayBufferError):
    """The path exists but holds no replay buffer."""


class EpisodeDataError(ReplayBufferError):
    """An episode's arrays do not fit the buffer (keys, shapes, dtypes, lengths, NaN)."""


class EpisodeMetaError(ReplayBufferError):
    """An episode's metadata is missing fields or has wrong types."""


class BufferLockedError(ReplayBufferError):
    """Another process is writing to this buffer."""


@dataclass(frozen=True)
class BufferSettings:
    """How new arrays are laid out; stored in the root attributes at creation."""

    image_compressor: str = "lz4"
    image_chunk_frames: int = 1
    lowdim_chunk_rows: int = 4096


def is_image_key(key: str) -> bool:
    return key.startswith(IMAGE_PREFIX)


class ReplayBuffer:
    """Episodes of robot data on disk (zarr 3) or in memory (numpy), with one API.

    Build one with `create`, `open`, `create_or_open`, `in_memory` or `to_memory`.
    """

    def __init__(self, *, arrays: dict[str, Any], episode_ends: np.ndarray, metas: list[dict],
                 settings: BufferSettings, root: zarr.Group | None = None, path: Path | None = None,
                 mode: str = "a", lock_fd: int | None = None) -> None:
        self._arrays = arrays          # key -> zarr.Array (disk) or np.ndarray (memory); capacity >= n_steps
        self._ends = episode_ends.astype(np.int64)
        self._metas = metas
        self.settings = settings
        self._root = root
        self.path = path
        self.mode = mode
        self._lock_fd = lock_fd

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, path: str | os.PathLike, *, image_compressor: str = "lz4", image_chunk_frames: int = 1,
               lowdim_chunk_rows: int = 4096, overwrite: bool = False) -> ReplayBuffer:
        """Create an empty buffer at `path` (an error if something is there, unless overwrite).

        The empty buffer is built beside `path` and renamed into place, so a crash never
        leaves a half-created buffer behind.
        """
        path = Path(path)
        settings = BufferSettings(image_compressor, int(image_chunk_frames), int(lowdim_chunk_rows))
        image_encoding(image_compressor)  # fail early on an unknown / unavailable compressor
        if path.exists() and not overwrite:
            raise ReplayBufferError(f"{path} already exists; use ReplayBuffer.open(path, mode='a') "
                                    "to append, or overwrite=True to replace it")
        path.parent.mkdir(parents=True, exist_ok=True)
        staging = path.parent / f".{path.name}.creating-{uuid.uuid4().hex[:8]}"
        root = zarr.open_group(zarr.storage.LocalStore(staging), mode="w")
        root.attrs[FORMAT_NAME] = {"version": FORMAT_VERSION, **asdict(settings)}
        root.require_group("data")
        meta = root.require_group("meta")
        meta.create_array("episode_ends", shape=(0,), chunks=(4096,), dtype="int64", fill_value=0)
        meta.attrs["episodes"] = []
        if path.exists():
            shutil.rmtree(path)
        os.rename(staging, path)
        return cls.open(path, mode="a")

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r") -> ReplayBuffer:
        """Open an existing buffer read-only ("r") or for appending ("a")."""
        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', got {mode!r}")
        path = Path(path)
        if not path.exists():
            hint = " (use ReplayBuffer.create or create_or_open to make one)" if mode == "a" else ""
            raise ReplayBufferNotFoundError(f"no replay buffer at {path}: path does not exist{hint}")
        _open_root(path, "r")  # is it a buffer at all? (before locking anything there)
        lock_fd = _acquire_writer_lock(path) if mode == "a" else None
        try:
            if mode == "a":
                _remove_partial_files(path)
            root = _open_root(path, mode)
            data, meta = root["data"], root["meta"]
            arrays = {key: data[key] for key in sorted(data.array_keys())}
            raw_ends = np.asarray(meta["episode_ends"][:], dtype=np.int64)
            raw_metas = meta.attrs.get("episodes")
            metas = list(raw_metas) if raw_metas is not None else None  # None: a foreign (DP) buffer
            capacity = min((a.shape[0] for a in arrays.values()), default=0)
            n = committed_prefix(raw_ends, capacity, len(metas) if metas is not None else None)
            metas = metas[:n] if metas is not None else [{} for _ in range(n)]
            settings = BufferSettings(**{k: v for k, v in root.attrs.get(FORMAT_NAME, {}).items()
                                         if k in BufferSettings.__dataclass_fields__})
        except BaseException:
            _release_writer_lock(lock_fd)
            raise
        return cls(arrays=arrays, episode_ends=raw_ends[:n], metas=metas, settings=settings,
                   root=root, path=path, mode=mode, lock_fd=lock_fd)

    @classmethod
    def create_or_open(cls, path: str | os.PathLike, **create_kwargs: Any) -> ReplayBuffer:
        """Open `path` for appending, creating an empty buffer there first if nothing exists."""
        if Path(path).exists():
            return cls.open(path, mode="a")
        return cls.create(path, **create_kwargs)

    @classmethod
    def in_memory(cls, **settings: Any) -> ReplayBuffer:
        """An empty buffer held in RAM (numpy arrays); same API, nothing on disk."""
        return cls(arrays={}, episode_ends=np.zeros(0, np.int64), metas=[], settings=BufferSettings(**settings))

    def to_memory(self, keys: Iterable[str] | None = None, episodes: Iterable[int] | None = None,
                  progress: bool = False) -> ReplayBuffer:
        """A copy in RAM of the committed episodes (optionally only some `keys` / `episodes`,
        which are then renumbered 0..len-1 in the given order)."""
        keys = self.keys() if keys is None else list(keys)
        self._check_known(keys)
        slices = [self.episode_slice(i) for i in (range(self.n_episodes) if episodes is None else episodes)]
        lengths = np.array([s.stop - s.start for s in slices], dtype=np.int64)
        arrays = {key: self._read_rows(key, slices) for key in tqdm(keys, desc="loading buffer", disable=not progress)}
        metas = [dict(self._metas[i]) for i in (range(self.n_episodes) if episodes is None else episodes)]
        return ReplayBuffer(arrays=arrays, episode_ends=np.cumsum(lengths), metas=metas, settings=self.settings)

    @classmethod
    def merge(cls, sources: Iterable[str | os.PathLike | ReplayBuffer], out: str | os.PathLike | None, *,
              overwrite: bool = False, progress: bool = True, **create_kwargs: Any) -> ReplayBuffer:
        """Concatenate the episodes of several buffers into a new one (`out=None`: in memory).

        Each copied episode's metadata gains `merged_from = {"source": ..., "episode": i}`.
        """
        buffers = [s if isinstance(s, ReplayBuffer) else cls.open(s, mode="r") for s in sources]
        if not buffers:
            raise ReplayBufferError("merge needs at least one source buffer")
        first = buffers[0]
        for rb in buffers[1:]:
            if rb.schema() != first.schema():
                raise EpisodeDataError(f"cannot merge {rb.name} into {first.name}: keys/shapes/dtypes differ: "
                                       f"{rb.schema()} vs {first.schema()}")
        dst = cls.in_memory(**create_kwargs) if out is None else cls.create(out, overwrite=overwrite, **create_kwargs)
        total = sum(rb.n_episodes for rb in buffers)
        with tqdm(total=total, desc="merging", disable=not progress) as bar:
            for rb in buffers:
                for i in range(rb.n_episodes):
                    meta = dict(rb.episode_meta(i), merged_from={"source": rb.name, "episode": i})
                    dst.add_episode(rb.get_episode(i), meta)
                    bar.update()
        return dst

    def close(self) -> None:
        """Release the writer lock (also done when the object is garbage collected)."""
        _release_writer_lock(self._lock_fd)
        self._lock_fd = None
        if self.mode == "a" and self._root is not None:
            self.mode = "r"

    def __enter__(self) -> ReplayBuffer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        _release_writer_lock(getattr(self, "_lock_fd", None))

    # ------------------------------------------------------------------ reading
    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "<memory>"

    @property
    def is_in_memory(self) -> bool:
        return self._root is None

    @property
    def n_episodes(self) -> int:
        return len(self._ends)

    def __len__(self) -> int:
        return self.n_episodes

    @property
    def n_steps(self) -> int:
        return int(self._ends[-1]) if len(self._ends) else 0

    @property
    def episode_ends(self) -> np.ndarray:
        return self._ends.copy()

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self._ends, prepend=0)

    @property
    def uncommitted_rows(self) -> int:
        """Rows an interrupted append left past the last committed episode (ignored, reused)."""
        return max((a.shape[0] for a in self._arrays.values()), default=0) - self.n_steps if self._root is not None else 0

    @property
    def nbytes(self) -> int:
        """Uncompressed size of the committed data."""
        return sum(self.n_steps * a.dtype.itemsize * int(np.prod(a.shape[1:])) for a in self._arrays.values())

    def keys(self) -> list[str]:
        return sorted(self._arrays)

    def __contains__(self, key: str) -> bool:
        return key in self._arrays

    def schema(self) -> dict[str, tuple[tuple[int, ...], str]]:
        """key -> (row shape, dtype string)."""
        return {k: (tuple(a.shape[1:]), str(a.dtype)) for k, a in sorted(self._arrays.items())}

    def array_info(self) -> dict[str, dict[str, Any]]:
        """key -> shape (committed), dtype, chunks, compressor; for summaries."""
        info = {}
        for key, arr in sorted(self._arrays.items()):
            is_zarr = isinstance(arr, zarr.Array)
            info[key] = {
                "shape": (self.n_steps, *arr.shape[1:]),
                "dtype": str(arr.dtype),
                "chunks": tuple(arr.chunks) if is_zarr else None,
                "compressor": describe_codecs(arr) if is_zarr else "memory",
            }
        return info

    def episode_slice(self, i: int) -> slice:
        i = self._check_index(i)
        return slice(int(self._ends[i - 1]) if i > 0 else 0, int(self._ends[i]))

    def get_episode(self, i: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """The arrays of episode `i` (copies)."""
        s = self.episode_slice(i)
        keys = self.keys() if keys is None else list(keys)
        self._check_known(keys)
        return {k: np.array(self.reader(k).read(s.start, s.stop)) for k in keys}

    def episode_meta(self, i: int) -> dict[str, Any]:
        return json.loads(json.dumps(self._metas[self._check_index(i)]))

    def episode_metas(self) -> list[dict[str, Any]]:
        return json.loads(json.dumps(self._metas))

    def reader(self, key: str) -> NumpyReader | ChunkReader:
        """Fast row access for `key`: `.read(start, stop)` (memory: a view; do not modify) and
        `.take(rows)`. Callers keep to rows below n_steps (arrays may hold uncommitted rows)."""
        self._check_known([key])
        arr = self._arrays[key]
        return NumpyReader(arr) if isinstance(arr, np.ndarray) else ChunkReader(arr)

    def _read_all(self, key: str) -> np.ndarray:
        return self._read_rows(key, [slice(0, self.n_steps)])

    def _read_rows(self, key: str, slices: list[slice], block: int = 1024) -> np.ndarray:
        """Rows of `key` in `slices`, concatenated; blocks are read in parallel threads
        (file reads and blosc decoding release the GIL)."""
        read = self.reader(key).read
        arr = self._arrays[key]
        out = np.empty((sum(s.stop - s.start for s in slices), *arr.shape[1:]), dtype=arr.dtype)
        jobs, dst = [], 0
        for s in slices:
            for start in range(s.start, s.stop, block):
                stop = min(start + block, s.stop)
                jobs.append((start, stop, dst))
                dst += stop - start

        def copy(job: tuple[int, int, int]) -> None:
            start, stop, at = job
            out[at:at + stop - start] = read(start, stop)

        with ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1)) as pool:
            list(pool.map(copy, jobs))
        return out

    # ------------------------------------------------------------------ writing
    def add_episode(self, data: Mapping[str, Any], meta: Mapping[str, Any]) -> int:
        """Append one episode (all keys, equal lengths) with its metadata; returns its index."""
        self._check_writable()
        values = self._check_episode(data)
        meta = check_episode_meta(meta)
        n_rows = len(next(iter(values.values())))
        start, stop, index = self.n_steps, self.n_steps + n_rows, self.n_episodes
        if self._root is None:
            self._append_memory(values, start, stop)
        else:
            self._append_disk(values, start, stop, index, meta)
        self._ends = np.append(self._ends, np.int64(stop))
        self._metas.append(meta)
        return index

    def drop_last_episode(self) -> None:
        """Remove the last committed episode (e.g. a demo the operator rejected)."""
        self._check_writable()
        if self.n_episodes == 0:
            raise ReplayBufferError(f"{self.name} has no episode to drop")
        k = self.n_episodes - 1
        new_end = int(self._ends[k - 1]) if k > 0 else 0
        if self._root is not None:
            ends = self._root["meta/episode_ends"]
            ends[k] = 0                                   # COMMIT of the drop
            ends.resize((k,))
            for arr in self._arrays.values():
                arr.resize((new_end, *arr.shape[1:]))
            self._root["meta"].attrs["episodes"] = self._metas[:k]
        self._ends = self._ends[:k]
        self._metas = self._metas[:k]

    def _append_disk(self, values: dict[str, np.ndarray], start: int, stop: int, index: int, meta: dict) -> None:
        data = self._root["data"]
        for key, value in values.items():
            arr = self._arrays.get(key)
            if arr is None or (self.n_episodes == 0 and (tuple(arr.shape[1:]), arr.dtype) != (value.shape[1:], value.dtype)):
                if arr is not None:   # leftover of an interrupted first append with another layout
                    del data[key]
                arr = self._arrays[key] = data.create_array(key, shape=(0, *value.shape[1:]), dtype=value.dtype,
                                                            **self._layout(key, value.shape[1:]))
            if arr.shape[0] != stop:
                arr.resize((stop, *arr.shape[1:]))
            arr[start:stop] = value
        if self.n_episodes == 0:      # an interrupted first append may have left other keys
            for key in set(self._arrays) - set(values):
                del data[key]
                del self._arrays[key]
        meta_group = self._root["meta"]
        meta_group.attrs["episodes"] = [*self._metas, meta]
        ends = meta_group["episode_ends"]
        if ends.shape[0] != index + 1:
            ends.resize((index + 1,))
        ends[index] = stop                               # COMMIT

    def _append_memory(self, values: dict[str, np.ndarray], start: int, stop: int) -> None:
        if self.n_episodes == 0:
            self._arrays = {}
        for key, value in values.items():
            arr = self._arrays.get(key)
            if arr is None or arr.shape[0] < stop:
                grown = np.empty((max(stop, 2 * start, 16), *value.shape[1:]), dtype=value.dtype)
                if arr is not None:
                    grown[:start] = arr[:start]
                arr = self._arrays[key] = grown
            arr[start:stop] = value

    def _layout(self, key: str, row_shape: tuple[int, ...]) -> dict[str, Any]:
        if is_image_key(key):
            return {"chunks": (self.settings.image_chunk_frames, *row_shape),
                    **image_encoding(self.settings.image_compressor)}
        return {"chunks": (self.settings.lowdim_chunk_rows, *row_shape), **lowdim_encoding()}

    # ------------------------------------------------------------------ checks
    def _check_writable(self) -> None:
        if self.mode != "a":
            raise ReplayBufferError(f"{self.name} is open read-only; use ReplayBuffer.open(path, mode='a')")

    def _check_index(self, i: int) -> int:
        if not isinstance(i, Integral):
            raise TypeError(f"episode index must be an int, got {type(i).__name__}")
        n = self.n_episodes
        if not -n <= i < n:
            raise IndexError(f"episode {i} out of range: {self.name} has {n} episodes")
        return int(i) % n

    def _check_known(self, keys: Iterable[str]) -> None:
        unknown = [k for k in keys if k not in self._arrays]
        if unknown:
            raise KeyError(f"{self.name} has no key(s) {unknown}; keys are {self.keys()}")

    def _check_episode(self, data: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """Validate one episode against the contract and this buffer; returns cast arrays."""
        if not isinstance(data, Mapping) or not data:
            raise EpisodeDataError("episode data must be a non-empty dict of key -> array")
        if self.n_episodes > 0 and set(data) != set(self._arrays):
            missing, extra = sorted(set(self._arrays) - set(data)), sorted(set(data) - set(self._arrays))
            raise EpisodeDataError(f"episode keys differ from {self.name}'s: missing {missing}, unexpected {extra}; "
                                   f"expected exactly {self.keys()}")
        values = {k: self._check_array(k, np.asarray(v)) for k, v in data.items()}
        lengths = {k: len(v) for k, v in values.items()}
        if len(set(lengths.values())) != 1:
            raise EpisodeDataError(f"episode keys have different lengths {lengths}; every key needs one row per step")
        if next(iter(lengths.values())) == 0:
            raise EpisodeDataError("episode has 0 steps")
        if "timestamp" in values and len(values["timestamp"]) > 1:
            steps = np.diff(values["timestamp"])
            if not np.all(steps > 0):
                bad = int(np.argmax(steps <= 0)) + 1
                raise EpisodeDataError(f"'timestamp' must increase strictly; row {bad} is "
                                       f"{values['timestamp'][bad]!r} after {values['timestamp'][bad - 1]!r}")
        return values

    def _check_array(self, key: str, value: np.ndarray) -> np.ndarray:
        if value.ndim == 0:
            raise EpisodeDataError(f"'{key}' must be an array with one row per step, got a scalar")
        existing = self._arrays.get(key) if self.n_episodes > 0 else None
        if is_image_key(key):
            if value.dtype != np.uint8 or value.ndim != 4 or value.shape[-1] != 3:
                raise EpisodeDataError(f"'{key}' must be uint8 frames (T, H, W, 3), got {value.dtype} {value.shape}")
            target_dtype, row_shape = np.dtype(np.uint8), value.shape[1:]
        elif key in KNOWN_KEYS:
            target_dtype, row_shape = KNOWN_KEYS[key]
            if not np.issubdtype(value.dtype, np.floating):
                raise EpisodeDataError(f"'{key}' must be floating point ({target_dtype}), got {value.dtype}")
        else:
            target_dtype = existing.dtype if existing is not None else value.dtype
            row_shape = tuple(existing.shape[1:]) if existing is not None else value.shape[1:]
            if not np.can_cast(value.dtype, target_dtype, casting="same_kind"):
                raise EpisodeDataError(f"'{key}' has dtype {value.dtype}; the buffer stores {target_dtype}")
        if existing is not None and tuple(existing.shape[1:]) != tuple(row_shape):
            raise EpisodeDataError(f"'{key}' rows must have shape {tuple(existing.shape[1:])} like the buffer's, "
                                   f"got {value.shape[1:]} (array shape {value.shape})")
        if value.shape[1:] != tuple(row_shape):
            raise EpisodeDataError(f"'{key}' must have shape (T, {', '.join(map(str, row_shape))}), got {value.shape}")
        if np.issubdtype(value.dtype, np.floating) and not np.all(np.isfinite(value)):
            bad = np.argwhere(~np.isfinite(value))[0]
            raise EpisodeDataError(f"'{key}' contains NaN/inf (first at row {bad[0]}: {value[tuple(bad)]!r}); "
                                   "low-dim data must be finite")
        return np.ascontiguousarray(value, dtype=target_dtype)

    def validate(self) -> None:
        """Check the committed content end to end; raises ReplayBufferError listing every problem."""
        problems = []
        if np.any(np.diff(self._ends, prepend=0) <= 0):
            problems.append("episode_ends is not strictly increasing")
        for key, arr in self._arrays.items():
            if arr.shape[0] < self.n_steps:
                problems.append(f"'{key}' has {arr.shape[0]} rows < n_steps {self.n_steps}")
        for i, meta in enumerate(self._metas):
            try:
                check_episode_meta(meta)
            except EpisodeMetaError as exc:
                problems.append(f"episode {i} metadata: {exc}")
        for key in self.keys():
            if is_image_key(key):
                continue
            values = self._read_all(key)
            if np.issubdtype(values.dtype, np.floating) and not np.all(np.isfinite(values)):
                problems.append(f"'{key}' contains NaN/inf at rows {np.unique(np.argwhere(~np.isfinite(values))[:, 0])[:10]}")
            if key == "timestamp":
                for i in range(self.n_episodes):
                    s = self.episode_slice(i)
                    if np.any(np.diff(values[s]) <= 0):
                        problems.append(f"episode {i}: timestamps do not increase strictly")
        if problems:
            raise ReplayBufferError(f"{self.name} failed validation:\n  " + "\n  ".join(problems))

    def __repr__(self) -> str:
        return f"ReplayBuffer({self.name!r}, mode={self.mode!r}, episodes={self.n_episodes}, steps={self.n_steps}, keys={self.keys()})"


# ---------------------------------------------------------------------- helpers
def committed_prefix(raw_ends: np.ndarray, capacity: int, n_metas: int | None) -> int:
    """Number of committed episodes: the longest prefix of episode_ends that is strictly
    increasing, positive, within every array's capacity and (for our buffers) has metadata."""
    n, prev = 0, 0
    limit = len(raw_ends) if n_metas is None else min(len(raw_ends), n_metas)
    while n < limit and prev < raw_ends[n] <= capacity:
        prev = int(raw_ends[n])
        n += 1
    return n


def check_episode_meta(meta: Mapping[str, Any]) -> dict[str, Any]:
    """Validate per-episode metadata; returns a plain JSON-compatible copy."""
    if not isinstance(meta, Mapping):
        raise EpisodeMetaError(f"episode meta must be a dict, got {type(meta).__name__}")
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise EpisodeMetaError(f"episode meta is missing {missing}; required fields: {list(REQUIRED_META)}")
    out: dict[str, Any] = {}
    for key, kind in REQUIRED_META.items():
        value = meta[key]
        if kind is str:
            ok = isinstance(value, str) and bool(value)
        elif kind is int:
            ok = isinstance(value, Integral) and not isinstance(value, (bool, np.bool_))
        elif kind is bool:
            ok = isinstance(value, (bool, np.bool_))
        else:
            ok = isinstance(value, Real) and not isinstance(value, (bool, np.bool_)) and math.isfinite(value)
            ok = ok and (key != "fps" or value > 0)
        if not ok:
            expect = {str: "a non-empty string", int: "an integer", bool: "a bool",
                      float: "a finite number" + (" > 0" if key == "fps" else "")}[kind]
            raise EpisodeMetaError(f"episode meta '{key}' must be {expect}, got {value!r}")
        out[key] = kind(value)
    for key, value in meta.items():
        if key in out:
            continue
        try:
            out[key] = json.loads(json.dumps(value))
        except (TypeError, ValueError) as exc:
            raise EpisodeMetaError(f"episode meta '{key}' is not JSON-serialisable: {value!r}") from exc
    return out


def _open_root(path: Path, mode: str) -> zarr.Group:
    try:
        root = zarr.open_group(zarr.storage.LocalStore(path, read_only=(mode == "r")), mode="r" if mode == "r" else "r+")
    except (zarr.errors.BaseZarrError, FileNotFoundError, KeyError) as exc:
        raise NotAReplayBufferError(f"{path} is not a replay buffer (no zarr group there: {exc})") from exc
    missing = [p for p in ("data", "meta", "meta/episode_ends") if p not in root]
    if missing:
        raise NotAReplayBufferError(f"{path} is not a replay buffer: missing {missing} "
                                    "(expected groups data/, meta/ and the array meta/episode_ends)")
    return root


def _remove_partial_files(path: Path) -> None:
    """Delete temporary files that a killed zarr write left behind (chunk dirs excluded)."""
    for folder in (path, path / "data", path / "meta", *(p for p in (path / "data").glob("*") if p.is_dir())):
        for leftover in folder.glob("*.partial"):
            leftover.unlink(missing_ok=True)


def _acquire_writer_lock(path: Path) -> int:
    """flock on the buffer's directory itself: no extra file, released by the kernel on any exit."""
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise BufferLockedError(f"{path} is already open for writing (by this or another process)") from None
    return fd


def _release_writer_lock(fd: int | None) -> None:
    if fd is not None:
        try:
            os.close(fd)
        except OSError:
            pass


