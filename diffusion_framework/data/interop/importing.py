"""Episodes from a foreign format into a new ReplayBuffer: metadata the source lacks is filled with
defaults, timestamps are synthesised from the fps when absent, and all of it is reported."""
from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.staging import staged_output
from diffusion_framework.data.replay_buffer import REQUIRED_META, ReplayBuffer, ReplayBufferError

DEFAULT_FPS = 10.0
# What an imported episode gets for each required field its source does not have. start_time and
# fps come from the source's timestamps when it has them (see `complete_episode`).
META_DEFAULTS: dict[str, Any] = {"operator": "unknown", "task": "unknown", "case": 0, "camera_setup": "unknown",
                                 "start_time": 0.0, "fps": DEFAULT_FPS, "success": True}


def parse_meta_args(entries: Iterable[str]) -> dict[str, Any]:
    """`--meta operator=alice --meta case=3` -> {"operator": "alice", "case": 3}, typed as REQUIRED_META
    says (success: true/false); other keys are kept as strings."""
    out: dict[str, Any] = {}
    for entry in entries:
        key, sep, text = entry.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InteropError(f"--meta {entry!r}: expected KEY=VALUE, e.g. operator=alice")
        kind = REQUIRED_META.get(key, str)
        try:
            if kind is bool:
                if text.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                out[key] = text.lower() in ("true", "1")
            else:
                out[key] = kind(text)
        except ValueError:
            raise InteropError(f"--meta {key}={text!r}: expected {kind.__name__}") from None
    return out


def stays_inside(path: Path, folder: Path) -> bool:
    """Whether `path`, a path a dataset's file leads to, stays inside the dataset's `folder`, also through symlinks."""
    try:
        return path.resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a NUL byte
        return False


def fps_from_timestamps(timestamp: np.ndarray) -> float | None:
    """Frames per second from an episode's timestamps (median step, 3 decimals); None if < 2 frames."""
    steps = np.diff(np.asarray(timestamp, dtype=np.float64))
    if len(steps) == 0 or np.median(steps) <= 0:
        return None
    return round(float(1.0 / np.median(steps)), 3)


@dataclass
class ImportReport:
    """What an import wrote and what it had to make up."""

    out: str
    episodes: int = 0
    steps: int = 0
    filled: Counter = field(default_factory=Counter)   # "field=value" -> episodes that got the default
    notes: list[str] = field(default_factory=list)     # conversions applied, keys skipped

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def lines(self) -> list[str]:
        out = [f"wrote {self.out}: {self.episodes} episodes, {self.steps} steps"]
        out += [f"  note: {n}" for n in self.notes]
        if self.filled:
            out.append("  metadata missing in the source, filled with defaults (set with --meta KEY=VALUE):")
            out += [f"    {item}  ({n} of {self.episodes} episodes)" for item, n in sorted(self.filled.items())]
        return out


def complete_episode(data: dict[str, np.ndarray], meta: Mapping[str, Any], overrides: Mapping[str, Any],
                     fps: float | None, report: ImportReport) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The episode with every required metadata field and a `timestamp` array.

    Precedence per field: --meta override, then (fps) the `fps` argument, then the source's own
    value, then (start_time, fps) the source's timestamps, then META_DEFAULTS (reported).
    Timestamps missing in the source are start_time + frame / fps (reported)."""
    meta = {**meta, **overrides}
    timestamp = data.get("timestamp")
    if fps is not None and "fps" not in overrides:
        meta["fps"] = fps
    elif "fps" not in meta and timestamp is not None and (measured := fps_from_timestamps(timestamp)) is not None:
        meta["fps"] = measured
    if "start_time" not in meta and timestamp is not None:
        meta["start_time"] = float(timestamp[0])
    for key, default in META_DEFAULTS.items():
        if key not in meta:
            meta[key] = default
            report.filled[f"{key}={default!r}"] += 1
    if timestamp is None:
        length = len(next(iter(data.values())))
        data = {**data, "timestamp": meta["start_time"] + np.arange(length, dtype=np.float64) / meta["fps"]}
        report.note("the source has no timestamps: timestamp = start_time + frame / fps")
    return data, meta


def write_buffer(out: str | os.PathLike, episodes: Iterable[tuple[dict[str, np.ndarray], dict[str, Any]]], *,
                 source: str, report: ImportReport, overrides: Mapping[str, Any], fps: float | None,
                 force: bool = False, image_compressor: str = "lz4") -> ImportReport:
    """A new ReplayBuffer at `out` holding `episodes` ((data, meta) pairs from the path `source`, meta
    possibly partial), written under a temporary name and renamed when complete (removed on any
    error); `out` never replaces the source or the current directory (see `staged_output`)."""
    with staged_output(out, force, source) as tmp:
        with ReplayBuffer.create(tmp, image_compressor=image_compressor) as rb:
            for i, (data, meta) in enumerate(episodes):
                data, meta = complete_episode(data, meta, overrides, fps, report)
                try:
                    rb.add_episode(data, meta)
                except ReplayBufferError as exc:  # the mapped episode breaks our contract: say where it came from
                    raise InteropError(f"{source}, episode {i}: {exc} (check the key map: --map)") from exc
            if rb.n_episodes == 0:
                raise InteropError(f"{source}: the source has no episodes")
            report.episodes, report.steps = rb.n_episodes, rb.n_steps
    return report
