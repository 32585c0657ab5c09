"""`python -m diffusion_framework.data inspect data/x.zarr [--json]`: what is in a buffer; `view`, `video`:
an episode in rerun or as an mp4; `import-dp`, `export-dp`, `import-lerobot`, `export-lerobot`: other
formats in and out (see each one's --help)."""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from diffusion_framework.common.optional import MissingExtraError
from diffusion_framework.data import video, view
from diffusion_framework.data.episodes import EpisodeViewError
from diffusion_framework.data.interop.cli import add_interop_commands
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.replay_buffer import ReplayBuffer, ReplayBufferError


def size_on_disk(path: Path) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(path) for f in files)


def _stats(values: np.ndarray) -> dict[str, float]:
    if len(values) == 0:
        return {}
    return {"min": float(values.min()), "mean": float(values.mean()), "max": float(values.max()),
            "total": float(values.sum())}


def buffer_summary(rb: ReplayBuffer) -> dict[str, Any]:
    """Everything `inspect` shows, as plain data."""
    metas = rb.episode_metas()
    lengths = rb.episode_lengths
    if "timestamp" in rb and rb.n_episodes:  # first to last frame, plus one frame period
        ts = rb.reader("timestamp").read(0, rb.n_steps)
        slices = [rb.episode_slice(i) for i in range(rb.n_episodes)]
        durations = np.array([ts[s.stop - 1] - ts[s.start] + 1 / m.get("fps", np.inf) for s, m in zip(slices, metas)])
    else:
        durations = np.array([n / m["fps"] for n, m in zip(lengths, metas) if "fps" in m])
    counts = lambda field: dict(sorted(Counter(str(m[field]) for m in metas if field in m).items()))  # noqa: E731
    successes = [bool(m["success"]) for m in metas if "success" in m]
    starts = [m["start_time"] for m in metas if "start_time" in m]
    return {
        "path": rb.name,
        "episodes": rb.n_episodes,
        "steps": rb.n_steps,
        "uncommitted_rows": rb.uncommitted_rows,
        "size_on_disk_bytes": size_on_disk(Path(rb.path)) if rb.path else None,
        "keys": {k: {**v, "shape": list(v["shape"]), "chunks": list(v["chunks"]) if v["chunks"] else None}
                 for k, v in rb.array_info().items()},
        "episode_length_steps": _stats(lengths.astype(float)),
        "duration_s": _stats(durations.astype(float)),
        "fps": counts("fps"),
        "success": {"count": sum(successes), "of": len(successes)},
        "operators": counts("operator"),
        "tasks": counts("task"),
        "cases": dict(sorted(Counter(int(m["case"]) for m in metas if "case" in m).items())),
        "camera_setups": counts("camera_setup"),
        "recorded": [min(starts), max(starts)] if starts else None,
    }


def _human_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return ""


def _fmt_stats(s: dict[str, float], unit: str, digits: int = 1) -> str:
    if not s:
        return "-"
    return f"min {s['min']:.{digits}f}  mean {s['mean']:.{digits}f}  max {s['max']:.{digits}f} {unit}"


def _fmt_counts(c: dict[Any, int]) -> str:
    return ", ".join(f"{k} ({v})" for k, v in c.items()) or "-"


def format_summary(s: dict[str, Any]) -> str:
    size = _human_bytes(s["size_on_disk_bytes"]) if s["size_on_disk_bytes"] is not None else "in memory"
    lines = [f"Replay buffer {s['path']}",
             f"  episodes   {s['episodes']}",
             f"  steps      {s['steps']:,}",
             f"  on disk    {size}"]
    if s["uncommitted_rows"]:
        lines.append(f"  note       {s['uncommitted_rows']} uncommitted rows from an interrupted append "
                     "(ignored; reused by the next append)")
    lines.append("  keys")
    rows = [("key", "shape", "dtype", "chunks", "compressor")]
    rows += [(k, str(tuple(v["shape"])), v["dtype"], str(tuple(v["chunks"])) if v["chunks"] else "-", v["compressor"])
             for k, v in s["keys"].items()]
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines += ["    " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    dur = s["duration_s"]
    succ = s["success"]
    rate = f"{100 * succ['count'] / succ['of']:.1f}% ({succ['count']}/{succ['of']})" if succ["of"] else "-"
    lines += [
        f"  length     {_fmt_stats(s['episode_length_steps'], 'steps', 0)}",
        f"  duration   {_fmt_stats(dur, 's')}" + (f"  (total {dur['total'] / 60:.1f} min)" if dur else ""),
        f"  fps        {_fmt_counts(s['fps'])}",
        f"  success    {rate}",
        f"  operators  {_fmt_counts(s['operators'])}",
        f"  tasks      {_fmt_counts(s['tasks'])}",
        f"  cases      {_fmt_counts(s['cases'])}",
        f"  cameras    {_fmt_counts(s['camera_setups'])}",
    ]
    if s["recorded"]:
        first, last = (datetime.fromtimestamp(t, timezone.utc).strftime("%Y-%m-%d %H:%M UTC") for t in s["recorded"])
        lines.append(f"  recorded   {first} .. {last}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m diffusion_framework.data", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    inspect = sub.add_parser("inspect", help="summarise a replay buffer")
    inspect.add_argument("path", type=Path)
    inspect.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    inspect.add_argument("--validate", action="store_true", help="also run the full consistency check")
    view.add_command(sub)
    video.add_command(sub)
    add_interop_commands(sub)
    args = parser.parse_args(argv)
    if "run" in args:  # a command of its own module; bad input is one line on stderr and exit status 2
        try:
            return args.run(args)
        except (ReplayBufferError, EpisodeViewError, InteropError, MissingExtraError, IndexError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    try:
        rb = ReplayBuffer.open(args.path, mode="r")
        summary = buffer_summary(rb)
        if args.validate:
            rb.validate()
            summary["valid"] = True
    except ReplayBufferError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
