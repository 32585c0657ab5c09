"""Diffusion Policy / UMI replay buffers (zarr v2: `data/<key>`, `meta/episode_ends`) in and out.

Sources are a `.zarr.zip` (zip store) or a `.zarr` directory; frames may be compressed with
imagecodecs' numcodecs codecs (JPEG 2000, JPEG XL), which are registered before reading.
"""
from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr
from zarr.core.sync import sync
from zarr.storage import LocalStore, ZipStore

from diffusion_framework.common.optional import optional
from diffusion_framework.data.contract import POSE_DIM
from diffusion_framework.data.interop import keymap
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.importing import ImportReport, write_buffer
from diffusion_framework.data.interop.staging import staged_output
from diffusion_framework.data.replay_buffer import ReplayBuffer, is_image_key

# Our key -> candidate source expressions, first match wins: Diffusion Policy's real-robot names,
# then UMI's. UMI's camera0_rgb is the gripper-mounted camera, i.e. our wrist camera_1.
DP_DEFAULTS: dict[str, list[str]] = {
    "camera_0": ["camera_0"],
    "camera_1": ["camera_1", "camera0_rgb"],
    "robot_eef_pose": ["robot_eef_pose", "robot0_eef_pos+robot0_eef_rot_axis_angle"],
    "robot_gripper_pwm": ["robot_gripper_pwm", "robot_gripper_qpos", "robot0_gripper_width"],
    "action": ["action"],
    "timestamp": ["timestamp"],
}
GRIPPER = "robot_gripper_pwm"
LOWDIM_CHUNK_ROWS = 4096
# An array may lack chunks (zarr reads them as its fill value: zarr 3 skips writing all-fill chunks),
# but only this much of them: a shape declared far beyond the chunks stored is a damaged or forged file.
MAX_FILL_BYTES = 256 << 20


def _register_image_codecs() -> None:
    codecs = optional("imagecodecs.numcodecs")  # the `codecs` extra
    if codecs is not None:  # else plain (blosc) stores still read; JPEG ones fail naming the codec
        codecs.register_codecs(verbose=False)


def open_dp_root(path: str | os.PathLike) -> zarr.Group:
    """The root group of a zarr v2 replay buffer (zip file or directory), checked for data/ and
    meta/episode_ends."""
    path = Path(path)
    if not path.exists():
        raise InteropError(f"{path} does not exist; expected a Diffusion Policy replay buffer "
                           "(a .zarr.zip file or a .zarr directory)")
    if (path / "zarr.json").is_file():
        raise InteropError(f"{path} is a zarr v3 store (our own buffer format needs no import); "
                           "expected a zarr v2 Diffusion Policy replay buffer")
    _register_image_codecs()
    try:
        store = ZipStore(path, mode="r") if path.is_file() else LocalStore(path, read_only=True)
        root = zarr.open_group(store, mode="r", zarr_format=2)
        missing = [p for p in ("data", "meta/episode_ends") if p not in root]
    except (zipfile.BadZipFile, zarr.errors.BaseZarrError, OSError, KeyError, ValueError) as exc:
        kind = "zip file" if path.is_file() else "zarr v2 directory"
        raise InteropError(f"{path}: not a readable {kind} ({type(exc).__name__}: {exc}); "
                           "expected a zarr v2 replay buffer with data/ and meta/episode_ends") from exc
    if missing:
        raise InteropError(f"{path} is not a Diffusion Policy replay buffer: missing {missing} "
                           "(expected the group data/ and the array meta/episode_ends)")
    return root


def stored_chunks(root: zarr.Group, array: zarr.Array, path: str) -> int:
    """How many chunks of `array` (at `path`) its store holds: the listed keys that name a cell of
    its chunk grid ("3.0", or "3/0" nested)."""
    grid = [math.ceil(s / c) for s, c in zip(array.shape, array.chunks)]

    async def names() -> list[str]:
        return [key[len(path) + 1:] async for key in root.store.list_prefix(f"{path}/")]

    def in_grid(name: str) -> bool:
        parts = name.split(".")
        return len(parts) == len(grid) and all(p.isdecimal() and int(p) < n for p, n in zip(parts, grid))

    return sum(map(in_grid, {name.replace("/", ".") for name in sync(names())}))


def check_stored_chunks(root: zarr.Group, array: zarr.Array, path: str, name: str) -> None:
    """The shape `array` declares, against the chunks actually stored: the ones missing (read as the
    fill value) may hold at most MAX_FILL_BYTES, so that a few bytes of metadata cannot make the
    import allocate gigabytes."""
    chunk_bytes = math.prod(array.chunks) * array.dtype.itemsize
    needed = math.prod(math.ceil(s / c) for s, c in zip(array.shape, array.chunks))
    held = stored_chunks(root, array, path)
    if (needed - held) * chunk_bytes > MAX_FILL_BYTES:
        fill_gib = (needed - held) * chunk_bytes / 2**30
        raise InteropError(f"{name}: {path} declares shape {array.shape} in {needed} chunks of {array.chunks}, "
                           f"the store holds {held} of them: the rest would be {fill_gib:.1f} GiB of fill value; "
                           "expected the chunks of every declared row (a damaged or forged store)")


def _read(root: zarr.Group, path: str, name: str) -> zarr.Array | zarr.Group:
    """The array (or group) at `path`, opened; an array's declared shape is checked against the chunks
    stored (`check_stored_chunks`) before any of it is read."""
    try:
        item = root[path]
    except Exception as exc:  # any codec / store failure of a foreign file is bad input
        raise _unreadable(name, path, exc) from exc
    if isinstance(item, zarr.Array):
        check_stored_chunks(root, item, path, name)
    return item


def _rows(array: zarr.Array, rows: slice, name: str, path: str) -> np.ndarray:
    """`rows` of `array` (at `path`) decoded."""
    try:
        return np.asarray(array[rows])
    except Exception as exc:  # any codec / store failure of a foreign file is bad input
        raise _unreadable(name, path, exc) from exc


def _unreadable(name: str, path: str, exc: Exception) -> InteropError:
    return InteropError(f"{name}: cannot read {path} ({type(exc).__name__}: {exc}); expected a zarr v2 array "
                        "with a numcodecs codec (blosc, zstd, imagecodecs_jpeg2k, imagecodecs_jpegxl, ...)")


def data_keys(root: zarr.Group, name: str) -> list[str]:
    """The arrays under data/, each opened (so an unreadable one is named). Listed from the store:
    zarr's own listing fails as a whole, without the key, on an array with an unknown codec."""
    async def names() -> list[str]:
        return [n async for n in root.store.list_dir("data") if not n.startswith(".")]

    return [k for k in sorted(sync(names())) if isinstance(_read(root, f"data/{k}", name), zarr.Array)]


def checked_episode_ends(ends: np.ndarray, rows: Mapping[str, int], name: str) -> np.ndarray:
    """meta/episode_ends as int64, checked: 1-D integers, strictly increasing from > 0, and the last
    equal to the row count of every array that is read."""
    if ends.ndim != 1 or not np.issubdtype(ends.dtype, np.integer) or len(ends) == 0:
        raise InteropError(f"{name}: meta/episode_ends must be a non-empty 1-D integer array, "
                           f"got {ends.dtype} {ends.shape}")
    ends = ends.astype(np.int64)
    steps = np.diff(ends, prepend=0)
    if np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0))
        raise InteropError(f"{name}: meta/episode_ends must increase strictly from > 0; element {bad} is "
                           f"{ends[bad]} after {ends[bad - 1] if bad else 0}")
    for key, n in rows.items():
        if n != ends[-1]:
            raise InteropError(f"{name}: meta/episode_ends ends at row {ends[-1]} but data/{key} has {n} rows; "
                               "expected the last episode end to equal every array's length")
    return ends


def _gripper(values: np.ndarray, source: str, scale: float, offset: float, report: ImportReport, name: str) -> np.ndarray:
    """robot_gripper_pwm from the source's gripper column: as is, or linearly converted (and said so)."""
    values = values.reshape(len(values), -1)
    if values.shape[1] != 1:
        raise InteropError(f"{name}: gripper source {source} has {values.shape[1]} columns; expected 1 "
                           "(choose one with --map robot_gripper_pwm=KEY[i:i+1])")
    if source == GRIPPER:
        return values
    report.note(f"the source has no gripper PWM: robot_gripper_pwm = {scale:g} * {source} + {offset:g} "
                "(set with --gripper-scale / --gripper-offset)")
    return scale * values.astype(np.float64) + offset


def _action(action: np.ndarray | None, pose: np.ndarray, gripper: np.ndarray, report: ImportReport,
            name: str) -> np.ndarray:
    """A 7-column action (target pose + gripper) from what the source has."""
    if action is None:
        report.note("the source has no action: action[t] = robot_eef_pose, robot_gripper_pwm at t+1 "
                    "(the last step repeats its own state)")
        state = np.concatenate([pose, gripper], axis=-1)
        return np.concatenate([state[1:], state[-1:]])
    action = action.reshape(len(action), -1)
    if action.shape[1] == POSE_DIM:
        report.note("the source's action is a 6-D pose: the measured robot_gripper_pwm is appended as its 7th value")
        return np.concatenate([action, gripper.astype(action.dtype)], axis=-1)
    if action.shape[1] == POSE_DIM + 1:
        return action
    raise InteropError(f"{name}: action has {action.shape[1]} columns; expected 6 (target pose) or 7 (pose + gripper)")


def read_dp_episodes(root: zarr.Group, name: str, mapping: dict[str, keymap.Expression], *, gripper_scale: float,
                     gripper_offset: float, report: ImportReport) -> Iterator[tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """(data, meta) per episode of a DP/UMI buffer, mapped to our keys."""
    if "robot_eef_pose" not in mapping:
        looked_for = " or ".join(DP_DEFAULTS["robot_eef_pose"])
        raise InteropError(f"{name}: no robot pose found in data/ (looked for {looked_for}); "
                           f"keys are {data_keys(root, name)}; name it with --map robot_eef_pose=...")
    used = sorted({s.key for expr in mapping.values() for s in expr})
    arrays = {k: _read(root, f"data/{k}", name) for k in used}  # opened and checked once
    ends = checked_episode_ends(_rows(_read(root, "meta/episode_ends", name), slice(None), name, "meta/episode_ends"),
                                {k: a.shape[0] for k, a in arrays.items()}, name)
    source_metas = root["meta"].attrs.get("episodes")   # written by our export-dp
    if not (isinstance(source_metas, list) and len(source_metas) == len(ends)):
        source_metas = [{} for _ in ends]
    if GRIPPER not in mapping:
        report.note("the source has no gripper: robot_gripper_pwm = 0")
    for i, (start, stop) in enumerate(zip(np.concatenate([[0], ends[:-1]]), ends)):
        rows = slice(int(start), int(stop))
        cache: dict[str, np.ndarray] = {}

        def read(key: str) -> np.ndarray:
            if key not in cache:
                cache[key] = _rows(arrays[key], rows, name, f"data/{key}")
            return cache[key]

        data = {target: keymap.gather(expr, read) for target, expr in mapping.items()}
        if GRIPPER in mapping:
            source = "+".join(map(str, mapping[GRIPPER]))
            data[GRIPPER] = _gripper(data[GRIPPER], source, gripper_scale, gripper_offset, report, name)
        else:
            data[GRIPPER] = np.zeros((stop - start, 1), np.float32)
        data["action"] = _action(data.get("action"), data["robot_eef_pose"], data[GRIPPER], report, name)
        yield data, {**source_metas[i], "imported_from": {"source": name, "format": "zarr v2 replay buffer",
                                                          "episode": i, "notes": list(report.notes)}}


def import_dp(src: str | os.PathLike, out: str | os.PathLike, *, overrides: Mapping[str, keymap.Expression | None],
              meta: Mapping[str, Any], fps: float | None = None, gripper_scale: float = 1.0, gripper_offset: float = 0.0,
              force: bool = False, image_compressor: str = "lz4") -> ImportReport:
    """A Diffusion Policy / UMI replay buffer at `src` as a new ReplayBuffer at `out`."""
    root = open_dp_root(src)
    available = data_keys(root, str(src))
    mapping = keymap.resolve(DP_DEFAULTS, overrides, available, str(src))
    report = ImportReport(out=str(out))
    report.note(f"keys: {keymap.describe(mapping)}")
    skipped = sorted(set(available) - {s.key for expr in mapping.values() for s in expr})
    if skipped:
        report.note(f"source keys not imported (add them with --map TARGET=KEY): {', '.join(skipped)}")
    episodes = read_dp_episodes(root, str(src), mapping, gripper_scale=gripper_scale, gripper_offset=gripper_offset,
                                report=report)
    return write_buffer(out, episodes, source=str(src), report=report, overrides=meta, fps=fps, force=force,
                        image_compressor=image_compressor)


def _dp_compressor(key: str, image_codec: str) -> numcodecs.abc.Codec | None:
    if is_image_key(key):
        if image_codec == "none":
            return None
        if image_codec == "jpeg2k":
            from imagecodecs.numcodecs import Jpeg2k
            return Jpeg2k(level=0)   # level 0: lossless
        raise InteropError(f"unknown --image-codec {image_codec!r}; expected 'jpeg2k' or 'none'")
    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)


def export_dp(buffer: str | os.PathLike, out: str | os.PathLike, *, image_codec: str = "jpeg2k",
              force: bool = False, block_rows: int = 1024) -> ReplayBuffer:
    """Our buffer as a Diffusion Policy zarr v2 zip: data/<key> (images chunked one frame each,
    JPEG 2000 lossless or uncompressed), meta/episode_ends, our episode metadata in meta's attributes."""
    rb = ReplayBuffer.open(buffer, mode="r")
    _dp_compressor("camera_", image_codec)  # an unknown codec fails before anything is written
    with staged_output(out, force, buffer) as tmp:
        store = ZipStore(tmp, mode="w")
        try:
            root = zarr.open_group(store, mode="w", zarr_format=2)
            data = root.create_group("data")
            for key, (row_shape, dtype) in rb.schema().items():
                rows = 1 if is_image_key(key) else max(1, min(LOWDIM_CHUNK_ROWS, rb.n_steps))
                arr = data.create_array(key, shape=(rb.n_steps, *row_shape), dtype=dtype, chunks=(rows, *row_shape),
                                        compressor=_dp_compressor(key, image_codec))
                reader = rb.reader(key)
                for start in range(0, rb.n_steps, block_rows):
                    stop = min(start + block_rows, rb.n_steps)
                    arr[start:stop] = reader.read(start, stop)
            meta = root.create_group("meta", attributes={"episodes": rb.episode_metas()})  # a zip entry is written once
            meta.create_array("episode_ends", data=rb.episode_ends, chunks=(max(1, rb.n_episodes),))
        finally:
            store.close()
    return rb
