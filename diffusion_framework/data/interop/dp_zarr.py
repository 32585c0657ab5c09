"""Diffusion Policy / UMI replay buffers (zarr v2: `data/<key>`, `meta/episode_ends`) in and out.

Sources are a `.zarr.zip` (zip store) or a `.zarr` directory; frames may be compressed with
imagecodecs' numcodecs codecs (JPEG 2000, JPEG XL), which are registered before reading.
Diffusion Policy's real-robot datasets keep their cameras beside the buffer: `<dataset>/replay_buffer.zarr`
(low-dimensional data only) and `<dataset>/videos/<episode>/<camera index>.mp4`; those videos are decoded
into one frame per step (`DpVideos`).
"""
from __future__ import annotations

import functools
import math
import os
import re
import zipfile
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr
from zarr.core.sync import sync
from zarr.storage import LocalStore, ZipStore

from diffusion_framework.common.image import crop_to_aspect_and_resize
from diffusion_framework.common.optional import optional
from diffusion_framework.data.contract import CAMERA_KEYS, POSE_DIM
from diffusion_framework.data.interop import keymap
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.importing import (DEFAULT_FPS, ImportReport, fps_from_timestamps, stays_inside,
                                                        write_buffer)
from diffusion_framework.data.interop.video import frames_at_steps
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
# The constructor arguments of Diffusion Policy's and UMI's own JPEG 2000 codec (diffusion_policy/codecs/
# imagecodecs_numcodecs.py, registered as imagecodecs_jpeg2k when their datasets load): zarr 2 builds an
# array's codec as Jpeg2k(**config), so an exported config may hold these keys only.
DP_JPEG2K_ARGS = ("level", "codecformat", "colorspace", "tile", "reversible", "bitspersample", "resolutions",
                  "numthreads", "verbose")
# Diffusion Policy's real-robot dataset layout (diffusion_policy/real_world/real_env.py writes it,
# real_data_conversion.py reads it): the buffer and the videos of camera i of episode e, named as DP's
# conversion names the arrays it makes of them (camera_<i>).
DP_BUFFER = "replay_buffer.zarr"
DP_VIDEOS = "videos"
_VIDEO_FILE = re.compile(r"^(\d+)\.mp4$")
DEFAULT_VIDEO_SIZE = (96, 96)   # (H, W) of imported video frames: task.image_size's default (conf/task/)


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
                           f"(a .zarr.zip file, a .zarr directory or a dataset folder holding {DP_BUFFER})")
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


def dp_dataset(src: Path) -> tuple[Path, Path | None]:
    """(the zarr v2 buffer to open, the real-robot dataset folder holding it or None): a dataset folder
    holding replay_buffer.zarr, or that replay_buffer.zarr itself, is Diffusion Policy's real-robot layout."""
    if src.is_dir() and (src / DP_BUFFER).is_dir():
        return src / DP_BUFFER, src
    if src.name == DP_BUFFER:
        return src, src.parent
    return src, None


@dataclass(frozen=True)
class DpVideos:
    """The camera videos of a Diffusion Policy real-robot dataset: `videos/<episode>/<camera index>.mp4`
    beside replay_buffer.zarr, camera index i being the source key camera_<i>. Frames are centre-cropped
    to the aspect of `size` (H, W) and resized, as our cameras do, one per step (`frames_at_steps`)."""

    dataset: Path
    cameras: dict[str, int]     # source key -> camera index, as episode 0's folder has them
    size: tuple[int, int]

    def path(self, episode: int, key: str) -> Path:
        return self.dataset / DP_VIDEOS / str(episode) / f"{self.cameras[key]}.mp4"

    def check(self, n_episodes: int, keys: Iterable[str]) -> None:
        """Every episode's video of each camera in `keys` is a file inside the dataset."""
        layout = f"{DP_VIDEOS}/<episode>/<camera index>.mp4 for each of the {n_episodes} episodes of {DP_BUFFER}"
        for episode in range(n_episodes):
            folder = self.dataset / DP_VIDEOS / str(episode)
            if not folder.is_dir():
                raise InteropError(f"{folder}: missing; expected episode {episode}'s camera videos ({layout})")
            for key in keys:
                path = self.path(episode, key)
                if not path.is_file():
                    raise InteropError(f"{path}: missing; expected camera {self.cameras[key]}'s video of episode "
                                       f"{episode} ({layout})")
                if not stays_inside(path, self.dataset):
                    raise InteropError(f"{path}: leads outside the dataset; expected a file inside {self.dataset}")

    def _transform(self, rgb: np.ndarray) -> np.ndarray:
        return crop_to_aspect_and_resize(rgb, self.size)

    def frames(self, episode: int, key: str, n_steps: int, rate: float) -> np.ndarray:
        """(n_steps, H, W, 3) uint8: the frames of camera `key` at an episode's steps, `rate` per second."""
        return frames_at_steps(self.path(episode, key), n_steps, rate, self._transform)


def find_dp_videos(dataset: Path, size: tuple[int, int]) -> DpVideos | None:
    """The dataset's videos, their cameras those of episode 0's folder; None without a videos/ folder."""
    folder = dataset / DP_VIDEOS
    if not folder.is_dir():
        return None
    first = folder / "0"
    names = sorted(p.name for p in first.iterdir()) if first.is_dir() else []
    cameras = sorted(int(m[1]) for m in map(_VIDEO_FILE.match, names) if m)
    if not cameras:
        raise InteropError(f"{first}: {'holds no <camera index>.mp4' if first.is_dir() else 'missing'}; expected "
                           f"episode 0's camera videos ({DP_VIDEOS}/<episode>/<camera index>.mp4, e.g. 0.mp4)")
    return DpVideos(dataset, {f"camera_{i}": i for i in cameras}, size)


def _step_rate(fps: float | None, timestamps: np.ndarray | None, n_steps: int, name: str, episode: int) -> float:
    """Steps per second of an episode, to align its videos with: `fps` (--fps), else its timestamps."""
    if fps is not None:
        return fps
    if n_steps == 1:
        return DEFAULT_FPS   # its one step takes the first frame at any rate
    rate = None if timestamps is None else fps_from_timestamps(timestamps)
    if rate is None:
        problem = "has no timestamp" if timestamps is None else "has timestamps that do not increase"
        raise InteropError(f"{name}, episode {episode}: {problem}; expected increasing data/timestamp (or --fps) "
                           f"to align the frames of {DP_VIDEOS}/ with the steps")
    return rate


def _used_keys(mapping: Mapping[str, keymap.Expression]) -> set[str]:
    """The source keys a key map reads."""
    return {source.key for expr in mapping.values() for source in expr}


def _episode_data(mapping: Mapping[str, keymap.Expression], arrays: Mapping[str, zarr.Array], rows: slice, name: str,
                  videos: DpVideos | None, video_keys: Collection[str], fps: float | None, episode: int
                  ) -> dict[str, np.ndarray]:
    """One episode (`rows` of the buffer) under our keys, each source read once: first the targets of
    the buffer's arrays, then those of `video_keys`, decoded at the rate of `fps` or of the timestamps."""
    read: Callable[[str], np.ndarray] = functools.cache(lambda key: _rows(arrays[key], rows, name, f"data/{key}"))
    from_videos = [t for t, expr in mapping.items() if any(s.key in video_keys for s in expr)]
    data = {target: keymap.gather(expr, read) for target, expr in mapping.items() if target not in from_videos}
    if from_videos:
        n = rows.stop - rows.start
        rate = _step_rate(fps, data.get("timestamp"), n, name, episode)
        frames = functools.cache(lambda key: videos.frames(episode, key, n, rate) if key in video_keys else read(key))
        data.update({target: keymap.gather(mapping[target], frames) for target in from_videos})
    return data


def read_dp_episodes(root: zarr.Group, name: str, mapping: dict[str, keymap.Expression], *, gripper_scale: float,
                     gripper_offset: float, report: ImportReport, videos: DpVideos | None = None,
                     fps: float | None = None) -> Iterator[tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """(data, meta) per episode of a DP/UMI buffer, mapped to our keys; the source keys of `videos`
    are decoded from its video files, one frame per step at `fps` or the episode's timestamps' rate."""
    if "robot_eef_pose" not in mapping:
        looked_for = " or ".join(DP_DEFAULTS["robot_eef_pose"])
        raise InteropError(f"{name}: no robot pose found in data/ (looked for {looked_for}); "
                           f"keys are {data_keys(root, name)}; name it with --map robot_eef_pose=...")
    used = sorted(_used_keys(mapping))
    video_keys = [k for k in used if videos is not None and k in videos.cameras]
    arrays = {k: _read(root, f"data/{k}", name) for k in used if k not in video_keys}  # opened and checked once
    ends = checked_episode_ends(_rows(_read(root, "meta/episode_ends", name), slice(None), name, "meta/episode_ends"),
                                {k: a.shape[0] for k, a in arrays.items()}, name)
    if video_keys:
        videos.check(len(ends), video_keys)   # every file there before any is decoded
    source_metas = root["meta"].attrs.get("episodes")   # written by our export-dp
    if not (isinstance(source_metas, list) and len(source_metas) == len(ends)):
        source_metas = [{} for _ in ends]
    if GRIPPER not in mapping:
        report.note("the source has no gripper: robot_gripper_pwm = 0")
    for i, (start, stop) in enumerate(zip(np.concatenate([[0], ends[:-1]]), ends)):
        data = _episode_data(mapping, arrays, slice(int(start), int(stop)), name, videos, video_keys, fps, i)
        if GRIPPER in mapping:
            source = "+".join(map(str, mapping[GRIPPER]))
            data[GRIPPER] = _gripper(data[GRIPPER], source, gripper_scale, gripper_offset, report, name)
        else:
            data[GRIPPER] = np.zeros((stop - start, 1), np.float32)
        data["action"] = _action(data.get("action"), data["robot_eef_pose"], data[GRIPPER], report, name)
        source_format = "zarr v2 replay buffer" + (f" and {DP_VIDEOS}/<episode>/<camera index>.mp4" if video_keys else "")
        yield data, {**source_metas[i], "imported_from": {"source": name, "format": source_format,
                                                          "episode": i, "notes": list(report.notes)}}


def _video_keys(videos: DpVideos, available: Iterable[str], name: str) -> list[str]:
    """The source keys of the videos' cameras, refused where data/ has an array of the same name."""
    clash = sorted(set(videos.cameras) & set(available))
    if clash:
        raise InteropError(f"{name}: {clash} are both arrays in data/ and cameras in {videos.dataset / DP_VIDEOS}; "
                           "expected each camera in one of them")
    return list(videos.cameras)


def _unfound_cameras(mapping: Mapping[str, keymap.Expression], overrides: Mapping[str, keymap.Expression | None],
                     dataset: Path | None, videos: DpVideos | None, report: ImportReport) -> None:
    """Our cameras the source has none for (and --map did not drop) are noted; for a real-robot dataset
    without videos/ that is refused: its cameras are only ever in videos/."""
    unfound = [t for t in CAMERA_KEYS if t not in mapping and t not in overrides]
    if not unfound:
        return
    drop = " ".join(f"--map {t}=" for t in unfound)
    if dataset is not None and videos is None:
        raise InteropError(f"{dataset / DP_VIDEOS}: missing; expected Diffusion Policy's camera videos "
                           f"({DP_VIDEOS}/<episode>/<camera index>.mp4) beside {DP_BUFFER}, whose data/ has no "
                           f"{' or '.join(unfound)} (to import it without them: {drop})")
    report.note(f"the source has no {' or '.join(unfound)}: not imported (name a source with --map {unfound[0]}=KEY)")


def import_dp(src: str | os.PathLike, out: str | os.PathLike, *, overrides: Mapping[str, keymap.Expression | None],
              meta: Mapping[str, Any], fps: float | None = None, gripper_scale: float = 1.0, gripper_offset: float = 0.0,
              force: bool = False, image_compressor: str = "lz4",
              video_size: tuple[int, int] = DEFAULT_VIDEO_SIZE) -> ImportReport:
    """A Diffusion Policy / UMI replay buffer at `src` as a new ReplayBuffer at `out`. `src` may also be a
    real-robot dataset folder (or its replay_buffer.zarr): its videos/ become camera keys, frames of
    `video_size` (H, W), one per step."""
    buffer, dataset = dp_dataset(Path(src))
    root = open_dp_root(buffer)
    available = data_keys(root, str(src))
    videos = find_dp_videos(dataset, video_size) if dataset is not None else None
    if videos is not None:
        available += _video_keys(videos, available, str(src))
    mapping = keymap.resolve(DP_DEFAULTS, overrides, available, str(src))
    report = ImportReport(out=str(out))
    _unfound_cameras(mapping, overrides, dataset, videos, report)
    report.note(f"keys: {keymap.describe(mapping)}")
    if videos is not None and set(videos.cameras) & _used_keys(mapping):
        report.note(f"camera_<i> <- {DP_VIDEOS}/<episode>/<i>.mp4: one frame per step (the first at or after its "
                    f"time), centre-cropped to the aspect of {video_size[0]}x{video_size[1]} and resized to it")
    skipped = sorted(set(available) - _used_keys(mapping))
    if skipped:
        report.note(f"source keys not imported (add them with --map TARGET=KEY): {', '.join(skipped)}")
    episodes = read_dp_episodes(root, str(src), mapping, gripper_scale=gripper_scale, gripper_offset=gripper_offset,
                                report=report, videos=videos, fps=fps)
    return write_buffer(out, episodes, source=str(src), report=report, overrides=meta, fps=fps, force=force,
                        image_compressor=image_compressor)


class DpJpeg2k(numcodecs.abc.Codec):
    """Lossless JPEG 2000 (imagecodecs' numcodecs codec) whose stored config has only the arguments of
    Diffusion Policy's and UMI's own `Jpeg2k` (DP_JPEG2K_ARGS), so that their zarr 2 code can build it.
    The keys left out (planar, mct, squeeze) are at imagecodecs' defaults, so imagecodecs reads the
    frames the same."""

    codec_id = "imagecodecs_jpeg2k"

    def __init__(self) -> None:
        from imagecodecs.numcodecs import Jpeg2k
        self._codec = Jpeg2k(level=0, verbose=0)   # level 0: lossless; verbose 0: DP's default, an int

    def encode(self, buf: Any) -> bytes:
        return self._codec.encode(buf)

    def decode(self, buf: Any, out: Any = None) -> Any:
        return self._codec.decode(buf, out)

    def get_config(self) -> dict[str, Any]:
        config = self._codec.get_config()
        return {"id": self.codec_id, **{key: config[key] for key in DP_JPEG2K_ARGS}}


def _dp_compressor(key: str, image_codec: str) -> numcodecs.abc.Codec | None:
    if is_image_key(key):
        if image_codec == "none":
            return None
        if image_codec == "jpeg2k":
            return DpJpeg2k()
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
