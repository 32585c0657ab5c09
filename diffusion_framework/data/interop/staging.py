"""Outputs that appear whole or not at all: written under a temporary name, renamed at the end, and
never in place of something whose loss would lose data (the current directory, the source, a file
that is not a conversion's output)."""
from __future__ import annotations

import os
import shutil
import signal
import threading
import uuid
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from diffusion_framework.data.interop.errors import InteropError

TMP_INFIX = ".tmp-"


def _remove(path: Path) -> None:
    """Delete a file or a directory tree."""
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink()


def _swap(tmp: Path, out: Path) -> None:
    """`tmp` renamed to `out`; an old `out` is renamed aside first and deleted last, so that at every
    moment one of them is whole (a run killed in between leaves `OUT.tmp-old-*`, named by the next)."""
    old = out.parent / f"{out.name}{TMP_INFIX}old-{uuid.uuid4().hex[:8]}"
    if out.exists():
        os.rename(out, old)
    os.rename(tmp, out)
    if old.exists():
        _remove(old)


def _discard(tmp: Path) -> None:
    """Delete what there is of a temporary output, as far as possible (what is left, the next run names)."""
    if tmp.is_dir():
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        tmp.unlink(missing_ok=True)


def is_replaceable(path: Path) -> bool:
    """Whether --force may replace `path`: an empty directory, a replay buffer (ours, or a zarr v2 one
    as a directory or a zip) or a LeRobot dataset directory."""
    if path.is_dir():
        return (not any(path.iterdir()) or (path / "meta/info.json").is_file()
                or ((path / "data").is_dir() and (path / "meta/episode_ends").is_dir()))
    try:
        with zipfile.ZipFile(path) as archive:
            return "meta/episode_ends/.zarray" in archive.namelist()
    except (zipfile.BadZipFile, OSError):
        return False


def checked_output(out: str | os.PathLike, force: bool, source: str | os.PathLike | None) -> Path:
    """`out` resolved (through symlinks), refused, naming it, where writing it could lose data: the
    current directory or a folder holding it, the source or a folder holding it, an existing path
    without `force`, and with `force` anything `is_replaceable` does not accept."""
    given, out = out, Path(out).resolve()
    if Path.cwd().is_relative_to(out):
        raise InteropError(f"{given}: is the current directory or a folder holding it ({out}); "
                           "choose a new path for the output")
    if source is not None and Path(source).resolve().is_relative_to(out):
        raise InteropError(f"{given}: is the source {source} or a folder holding it; choose a new path for the output")
    if out.exists() and not force:
        raise InteropError(f"{given} already exists; choose another output path or pass --force to replace it")
    if out.exists() and not is_replaceable(out):
        raise InteropError(f"{given} exists and is not a replay buffer or LeRobot dataset; --force replaces only "
                           "those (or an empty directory): remove it yourself or choose another output path")
    return out


def leftovers(out: str | os.PathLike) -> list[Path]:
    """Temporary outputs `OUT.tmp-*` beside `out`: from a killed run (or one still running)."""
    out = Path(out).resolve()
    prefix = out.name + TMP_INFIX
    return sorted(p for p in out.parent.iterdir() if p.name.startswith(prefix)) if out.parent.is_dir() else []


@contextmanager
def _sigterm_raises() -> Iterator[None]:
    """Within the block SIGTERM raises SystemExit (status 143, as the signal's own) so that cleanup
    runs; only where SIGTERM has its default action, and in the main thread (where handlers run)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return

    def terminate(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextmanager
def staged_output(out: str | os.PathLike, force: bool = False,
                  source: str | os.PathLike | None = None) -> Iterator[Path]:
    """A fresh temporary path `OUT.tmp-xxxxxxxx` beside `out` (file or directory, as the block
    writes it): renamed to `out` if the block succeeds, removed if it raises or SIGTERM arrives in it.
    `out` is checked first (`checked_output`: never the current directory or `source`; an existing
    one only with `force`) and only replaced once the new output is complete."""
    out = checked_output(out, force, source)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f"{out.name}{TMP_INFIX}{uuid.uuid4().hex[:8]}"
    try:
        with _sigterm_raises():
            yield tmp
        _swap(tmp, out)   # SIGTERM has its own effect again here: the swap is never cut short by cleanup
    finally:
        _discard(tmp)
