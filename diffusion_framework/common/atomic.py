"""Files written atomically: a temporary file beside the target, flushed to disk, renamed over it."""
from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import BinaryIO


@contextmanager
def replaced_atomically(path: str) -> Iterator[str]:
    """A fresh temporary path beside `path`: renamed over `path` if the block succeeds, removed if not."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.splitext(path)[1], dir=directory)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)  # atomic on POSIX and Windows
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_atomically(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> str:
    """Call `write` on a temporary file, flush it to disk and rename it to `path`: a crash never
    leaves a half-written `path` behind."""
    path = os.fspath(path)
    with replaced_atomically(path) as tmp, open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    return path
