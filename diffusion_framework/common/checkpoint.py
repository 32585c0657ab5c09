"""Checkpoint files: written atomically (temporary file + rename), loaded with clear errors.

A checkpoint is read with `torch.load(weights_only=True)`: tensors, numbers, strings, containers, and
the numpy arrays of the RNG states (`SAFE_GLOBALS`), never other code. A file that names anything else
(a pickle payload, another program's checkpoint) is refused, naming what it asks for.
"""
from __future__ import annotations

import os
import pickle
import shutil
from collections.abc import Callable
from typing import Any, BinaryIO

import numpy as np
import torch

from diffusion_framework.common.atomic import replaced_atomically, write_atomically


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> str:
    """Write `payload` to `path` atomically (`write_atomically`)."""
    return write_atomically(path, lambda f: torch.save(payload, f))


def copy_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> str:
    """Make `dst` a copy of file `src` (a hard link where the file system allows), atomically."""
    dst = os.fspath(dst)
    with replaced_atomically(dst) as tmp:
        os.remove(tmp)  # os.link needs a free name
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)
    return dst


SAFE_GLOBALS = [np._core.multiarray._reconstruct, np.ndarray, np.dtype,  # numpy's RNG state: an array of uint32
                type(np.dtype(np.uint32))]


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read, with what is wrong with it."""


def unreadable(kind: str, path: str, err: Exception, diagnose: Callable[[BinaryIO, int], str]) -> CheckpointError:
    """The error for file `path` its reader raised `err` on: `diagnose(file, size)` says what is wrong
    with a non-empty file."""
    size = os.path.getsize(path)
    if size == 0:
        what = "it is empty (0 bytes)"
    else:
        with open(path, "rb") as f:
            what = diagnose(f, size)
    return CheckpointError(f"{kind} {path!r} cannot be read: {what} ({type(err).__name__})")


def _zip_trouble(f: BinaryIO, size: int) -> str:
    """Why torch cannot read a checkpoint: cut short, or not a torch file (a zip archive) at all."""
    head = f.read(4)
    f.seek(max(0, size - 65_557))  # a zip archive ends with its directory's end record
    tail = f.read()
    if head != b"PK\x03\x04":
        return f"it is not a torch checkpoint (a zip archive); its first bytes are {head!r}"
    if b"PK\x05\x06" not in tail:
        return f"it looks truncated: a zip archive cut short at {size} bytes (copied or killed while being written?)"
    return f"its {size} bytes are a zip archive torch cannot read"


def unsafe_globals(path: str) -> list[str]:
    """The globals beyond `SAFE_GLOBALS` that torch checkpoint (zip archive) `path` names; [] for a file
    that is not one."""
    safe = {f"{f.__module__}.{f.__name__}" for f in SAFE_GLOBALS}
    try:
        return [g for g in torch.serialization.get_unsafe_globals_in_checkpoint(path) if g not in safe]
    except Exception:  # noqa: BLE001 - not a zip archive, or one torch cannot list: unreadable, not refused
        return []


def load_checkpoint(path: str | os.PathLike, required: tuple[str, ...] = ("cfg", "model"),
                    map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by `save_checkpoint`; `required` keys must be present."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path!r} does not exist")
    try:
        with torch.serialization.safe_globals(SAFE_GLOBALS):
            payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        wanted = unsafe_globals(path)
        if wanted:
            raise CheckpointError(f"checkpoint {path!r} is refused: it names {wanted}, which loading would import or "
                                  "call; a checkpoint of this framework holds only tensors, numbers, strings and numpy "
                                  "arrays (files from others are data, never code)") from err
        raise unreadable("checkpoint", path, err, _zip_trouble) from err
    except Exception as err:  # noqa: BLE001 - unpickling raises many types; all mean "unreadable"
        raise unreadable("checkpoint", path, err, _zip_trouble) from err
    if not isinstance(payload, dict):
        raise ValueError(f"checkpoint {path!r} holds a {type(payload).__name__}, expected a dict")
    missing = [k for k in required if k not in payload]
    if missing:
        raise KeyError(f"checkpoint {path!r} lacks keys {missing}; has {sorted(payload)}")
    return payload
