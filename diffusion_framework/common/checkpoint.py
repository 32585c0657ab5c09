"""Checkpoint files: written atomically (temporary file + rename), loaded with clear errors."""
from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch


@contextmanager
def _replaced_atomically(path: str) -> Iterator[str]:
    """A fresh temporary path beside `path`: renamed over `path` if the block succeeds, removed if not."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".ckpt", dir=directory)
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)  # atomic on POSIX and Windows
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> str:
    """Write `payload` to `path` so that a crash never leaves a half-written file behind.

    The bytes go to a temporary file in the same directory, are flushed to disk, and the file is
    then renamed over `path`.
    """
    path = os.fspath(path)
    with _replaced_atomically(path) as tmp, open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    return path


def copy_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> str:
    """Make `dst` a copy of checkpoint `src` (a hard link where the file system allows), atomically."""
    dst = os.fspath(dst)
    with _replaced_atomically(dst) as tmp:
        os.remove(tmp)  # os.link needs a free name
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
    return dst


def load_checkpoint(path: str | os.PathLike, required: tuple[str, ...] = ("cfg", "model"),
                    map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by `save_checkpoint`; `required` keys must be present."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path!r} does not exist")
    # Our own files: they hold RNG states and configs, not only tensors.
    payload = torch.load(path, map_location=map_location, weights_only=False)
    if not isinstance(payload, dict):
        raise ValueError(f"checkpoint {path!r} holds a {type(payload).__name__}, expected a dict")
    missing = [k for k in required if k not in payload]
    if missing:
        raise KeyError(f"checkpoint {path!r} lacks keys {missing}; has {sorted(payload)}")
    return payload
