"""Outputs that appear whole or not at all: written under a temporary name, renamed at the end."""
from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from diffusion_framework.data.interop.errors import InteropError


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextmanager
def staged_output(out: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """A fresh temporary path `OUT.tmp-xxxxxxxx` beside `out` (file or directory, as the block
    writes it): renamed to `out` if the block succeeds, removed if it raises. An existing `out` is
    refused unless `force`, and is only replaced once the new output is complete."""
    out = Path(out)
    if (out.exists() or out.is_symlink()) and not force:
        raise InteropError(f"{out} already exists; choose another output path or pass --force to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f"{out.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        yield tmp
        if out.exists() or out.is_symlink():
            _remove(out)
        os.rename(tmp, out)
    finally:
        _remove(tmp)
