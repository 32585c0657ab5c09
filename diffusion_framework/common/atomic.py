"""Files others read, written whole or not at all: a temporary file beside the target, renamed over it.

The one way the package writes such a file: run files, checkpoints and policy files, a trial's trial.json
and action log, summary.json and the reports, a study's done-markers, the web ballot's tokens, calibration
files, videos. The temporary file is `.tmp-<random><the target's suffix>` in the target's folder (one file
system, so the rename is atomic on POSIX and Windows): a killed writer leaves at most such a file, never a
half-written target, and `is_temporary` tells the two apart. A new file gets the permissions `open` would
give it (0o666 less the umask), or 0o600 whatever the umask with `private=True`.
"""
from __future__ import annotations

import json
import os
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, BinaryIO

TMP_PREFIX = ".tmp-"


def is_temporary(name: str | os.PathLike) -> bool:
    """Whether the file `name` is a temporary file of this module (being written, or left by a killed writer)."""
    return os.path.basename(os.fspath(name)).startswith(TMP_PREFIX)


class PendingFile:
    """A fresh, empty temporary file `tmp` beside `path`, for a writer that opens a path itself or writes
    over time (a video): `commit()` renames it over `path`, `discard()` removes it."""

    def __init__(self, path: str | os.PathLike, private: bool = False) -> None:
        self.path = os.fspath(path)
        directory = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(directory, exist_ok=True)
        suffix = os.path.splitext(self.path)[1]
        while True:
            self.tmp = os.path.join(directory, f"{TMP_PREFIX}{secrets.token_hex(6)}{suffix}")
            try:
                os.close(os.open(self.tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o666))
                return
            except FileExistsError:
                continue

    def commit(self) -> str:
        """Rename the temporary file over `path` (atomic); returns `path`."""
        os.replace(self.tmp, self.path)
        return self.path

    def discard(self) -> None:
        """Remove the temporary file (if it is still there)."""
        if os.path.lexists(self.tmp):
            os.remove(self.tmp)


@contextmanager
def replaced_atomically(path: str | os.PathLike, private: bool = False) -> Iterator[str]:
    """A fresh temporary path beside `path`: renamed over `path` if the block succeeds, removed if not."""
    pending = PendingFile(path, private)
    try:
        yield pending.tmp
        pending.commit()
    finally:
        pending.discard()


def write_atomically(path: str | os.PathLike, data: bytes | str | Callable[[BinaryIO], object],
                     private: bool = False) -> str:
    """Write `data` (bytes; str, as UTF-8; or a function writing to a binary file) to a temporary file, flush it
    to disk and rename it to `path`: a crash never leaves a half-written `path` behind. Returns `path`."""
    with replaced_atomically(path, private) as tmp, open(tmp, "wb") as f:
        if callable(data):
            data(f)
        else:
            f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    return os.fspath(path)


def write_json_atomically(path: str | os.PathLike, value: Any, private: bool = False, **dumps: Any) -> str:
    """`value` as JSON (`json.dumps(value, **dumps)`, then a newline) written by `write_atomically`."""
    return write_atomically(path, json.dumps(value, **dumps) + "\n", private)
