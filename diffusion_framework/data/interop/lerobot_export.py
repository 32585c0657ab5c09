"""Our buffer as a LeRobotDataset v3.0 directory (layout in `lerobot`)."""
from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from diffusion_framework.common.mp4 import Mp4Writer
from diffusion_framework.data.contract import ACTION_DIM
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.lerobot import (ABSOLUTE_TIMESTAMP, ACTION, CHUNKS_SIZE, CODEBASE_VERSION, DATA_PATH,
                                                      EPISODES_PATH, EXTRA_META, IMAGES, INFO_PATH, META_COLUMNS, QUANTILES,
                                                      STATE, STATE_NAMES, STATS_PATH, TASKS_PATH, VIDEO_PATH, fill_path,
                                                      pyarrow_module, stats_column)
from diffusion_framework.data.interop.staging import staged_output
from diffusion_framework.data.interop.video import check_frame_size
from diffusion_framework.data.replay_buffer import ReplayBuffer, is_image_key

DEFAULT_PIX_FMT = "yuv420p"   # LeRobot's: browsers (its dataset viewer) and hardware decoders play it
VIDEO_GOP = 2                 # a key frame every 2 frames, as LeRobot writes them (fast seeking)


@dataclass(frozen=True)
class VideoEncoder:
    """One way to write LeRobot's mp4 files: a PyAV encoder and its settings."""

    library: str                  # the PyAV / FFmpeg encoder
    codec: str                    # the stream's codec as info.json's video.codec names it
    crf: int                      # default constant quality (lower: better, larger)
    preset: int | str
    pix_fmts: tuple[str, ...]     # what it encodes (of video.PIX_FMTS)
    extra: dict[str, str] = field(default_factory=dict)

    def options(self, crf: int) -> dict[str, str]:
        return {"g": str(VIDEO_GOP), "crf": str(crf), "preset": str(self.preset), **self.extra}


# av1 is LeRobot's default (VideoEncoderConfig: libsvtav1, yuv420p, g 2, crf 30, preset 12, fast-decode 0);
# h264 also encodes yuv444p (full colour resolution, which browsers do not play).
VIDEO_ENCODERS = {
    "av1": VideoEncoder("libsvtav1", "av1", 30, 12, ("yuv420p",), {"svtav1-params": "fast-decode=0"}),
    "h264": VideoEncoder("libx264", "h264", 10, "veryfast", ("yuv420p", "yuv444p")),
}


def default_vcodec(pix_fmt: str) -> str:
    """av1 where it can encode `pix_fmt` and this PyAV has libsvtav1, else h264."""
    av1 = VIDEO_ENCODERS["av1"]
    return "av1" if pix_fmt in av1.pix_fmts and av1.library in av.codecs_available else "h264"


def video_encoder(vcodec: str, pix_fmt: str) -> VideoEncoder:
    """The encoder of `vcodec`, checked to exist in this PyAV and to encode `pix_fmt`."""
    if vcodec not in VIDEO_ENCODERS:
        raise InteropError(f"unknown video codec {vcodec!r}; expected one of {sorted(VIDEO_ENCODERS)}")
    encoder = VIDEO_ENCODERS[vcodec]
    if pix_fmt not in encoder.pix_fmts:
        others = [c for c, e in VIDEO_ENCODERS.items() if pix_fmt in e.pix_fmts]
        raise InteropError(f"{vcodec} video ({encoder.library}) encodes {', '.join(encoder.pix_fmts)}, not {pix_fmt!r}"
                           + (f"; use --vcodec {others[0]} for {pix_fmt}" if others else ""))
    if encoder.library not in av.codecs_available:
        raise InteropError(f"this PyAV {av.__version__} has no {encoder.library} encoder for {vcodec} video; "
                           f"choose another --vcodec of {sorted(VIDEO_ENCODERS)}")
    return encoder


class LeRobotVideo(Mp4Writer):
    """An `Mp4Writer` whose stream is `encoder`'s (Mp4Writer's own is H.264 only): frames appended
    episode after episode, frame i at time i / fps, the file finished by `close`."""

    def __init__(self, path: Path, fps: float, encoder: VideoEncoder, crf: int, pix_fmt: str) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        super().__init__(str(path), fps, crf=crf, pix_fmt=pix_fmt)
        self.encoder, self.codec, self.options = encoder, encoder.codec, encoder.options(crf)
        os.environ.setdefault("SVT_LOG", "1")   # libsvtav1: errors only, not its ~40 lines of settings per file

    def _open(self, tmp: str, h: int, w: int) -> tuple[Any, Any]:
        container = av.open(tmp, "w")
        rate = Fraction(self.fps).limit_denominator(1001)
        stream = container.add_stream(self.encoder.library, rate=rate, options=self.options)
        stream.width, stream.height, stream.pix_fmt, stream.time_base = w, h, self.pix_fmt, 1 / rate
        return container, stream


def numeric_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's statistics of a feature's rows (n,) or (n, k), per column: min, max, mean, std, the
    QUANTILES (numpy's linear interpolation) and count [n]."""
    rows = values.reshape(len(values), -1).astype(np.float64)
    stats = {"min": rows.min(axis=0), "max": rows.max(axis=0), "mean": rows.mean(axis=0), "std": rows.std(axis=0)}
    stats.update(zip(QUANTILES, np.quantile(rows, list(QUANTILES.values()), axis=0)))
    return {**stats, "count": np.array([len(rows)])}


def level_counts(frames: np.ndarray) -> np.ndarray:
    """(channels, 256): how many pixels of (T, H, W, channels) uint8 frames have each level."""
    return np.stack([np.bincount(frames[..., c].ravel(), minlength=256) for c in range(frames.shape[-1])])


def image_stats(counts: np.ndarray, n_frames: int) -> dict[str, np.ndarray]:
    """LeRobot's statistics of frames from their `level_counts`: per channel, shape (channels, 1, 1),
    of the pixels scaled to [0, 1], exactly as `numeric_stats` of all pixels gives them; count
    [frames] (LeRobot counts images, not pixels)."""
    levels = np.arange(counts.shape[1]) / 255.0
    n = counts.sum(axis=1)
    mean = counts @ levels / n
    std = np.sqrt((counts * np.square(levels - mean[:, None])).sum(axis=1) / n)
    ranks = np.cumsum(counts, axis=1)              # level of the k-th smallest pixel: first rank > k

    def kth(k: np.ndarray) -> np.ndarray:
        return levels[[np.searchsorted(r, kc, side="right") for r, kc in zip(ranks, k)]]

    stats = {"min": kth(np.zeros_like(n)), "max": kth(n - 1), "mean": mean, "std": std}
    for key, q in QUANTILES.items():
        position = q * (n - 1)                      # numpy's "linear": between the floor and next order statistic
        below = np.floor(position).astype(np.int64)
        lo, hi = kth(below), kth(np.minimum(below + 1, n - 1))
        stats[key] = lo + (position - below) * (hi - lo)
    return {**{k: v.reshape(-1, 1, 1) for k, v in stats.items()}, "count": np.array([n_frames])}


class FeatureStats:
    """One feature's statistics over the episodes added so far: `add` returns an episode's own (the
    episodes table's stats/* columns), `total` those of all of them (stats.json). Numbers are kept
    (exact quantiles need them all); frames only as their `level_counts`."""

    def __init__(self, image: bool) -> None:
        self.image, self.rows, self.counts, self.n_frames = image, [], 0, 0

    def add(self, values: np.ndarray) -> dict[str, np.ndarray]:
        if not self.image:
            self.rows.append(values)
            return numeric_stats(values)
        counts = level_counts(values)
        self.counts, self.n_frames = self.counts + counts, self.n_frames + len(values)
        return image_stats(counts, len(values))

    def total(self) -> dict[str, np.ndarray]:
        return image_stats(self.counts, self.n_frames) if self.image else numeric_stats(np.concatenate(self.rows))


def _as_lists(stats: Mapping[str, np.ndarray]) -> dict[str, Any]:
    return {key: value.tolist() for key, value in stats.items()}


def _tasks_table(tasks: list[str]) -> Any:
    """meta/tasks.parquet: columns task_index, task, with pandas metadata naming `task` the index
    (LeRobot reads the file with pandas and looks tasks up by that index)."""
    pa = pyarrow_module()
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                     "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _scalar_feature(dtype: str) -> dict[str, Any]:
    return {"dtype": dtype, "shape": [1], "names": None}


def _video_info(h: int, w: int, fps: float, encoder: VideoEncoder, crf: int, pix_fmt: str) -> dict[str, Any]:
    """A video feature's info, as LeRobot's get_video_info writes it (the stream's, then its encoder settings)."""
    return {"video.height": h, "video.width": w, "video.codec": encoder.codec, "video.pix_fmt": pix_fmt,
            "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False,
            "video.g": VIDEO_GOP, "video.crf": crf, "video.preset": encoder.preset, "video.fast_decode": 0,
            "video.video_backend": "pyav", "video.extra_options": {}, "is_depth_map": False}


def _features(cameras: dict[str, tuple[int, int]], fps: float, video: dict[str, Any]) -> dict[str, Any]:
    features: dict[str, Any] = {
        STATE: {"dtype": "float32", "shape": [ACTION_DIM], "names": STATE_NAMES},
        ACTION: {"dtype": "float32", "shape": [ACTION_DIM], "names": STATE_NAMES},
    }
    for camera, (h, w) in cameras.items():
        features[IMAGES + camera] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": _video_info(h, w, fps, **video)}
    features["timestamp"] = _scalar_feature("float32")
    features[ABSOLUTE_TIMESTAMP] = _scalar_feature("float64")
    for key in ("frame_index", "episode_index", "index", "task_index"):
        features[key] = _scalar_feature("int64")
    return features


def _common_fps(rb: ReplayBuffer) -> float:
    rates = sorted({float(m["fps"]) for m in rb.episode_metas()})
    if len(rates) != 1:
        raise InteropError(f"{rb.name}: episodes have different fps {rates}; a LeRobot dataset has one fps")
    return rates[0]


def _frame_columns(ep: dict[str, np.ndarray], rows: slice, episode: int, task_index: int,
                   fps: float) -> dict[str, np.ndarray]:
    """One episode's rows of data/*.parquet."""
    n = rows.stop - rows.start
    frame_index = np.arange(n, dtype=np.int64)
    return {
        STATE: np.concatenate([ep["robot_eef_pose"], ep["robot_gripper_pwm"]], axis=1).astype(np.float32),
        ACTION: ep["action"].astype(np.float32),
        "timestamp": (frame_index / fps).astype(np.float32),
        ABSOLUTE_TIMESTAMP: ep["timestamp"],
        "frame_index": frame_index,
        "episode_index": np.full(n, episode, np.int64),
        "index": np.arange(rows.start, rows.stop, dtype=np.int64),
        "task_index": np.full(n, task_index, np.int64),
    }


def _episode_row(episode: int, meta: Mapping[str, Any], rows: slice, video_spans: Mapping[str, tuple[float, float]],
                 stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, Any]:
    """One row of meta/episodes/*.parquet: where the episode is, our metadata and the episode's statistics."""
    row: dict[str, Any] = {"episode_index": episode, "tasks": [meta["task"]], "length": rows.stop - rows.start,
                           "data/chunk_index": 0, "data/file_index": 0,
                           "dataset_from_index": rows.start, "dataset_to_index": rows.stop}
    for key, (start, stop) in video_spans.items():
        row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                    f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": stop})
    row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
    row.update({key: meta[key] for key in META_COLUMNS if key in meta})
    row[EXTRA_META] = json.dumps({k: v for k, v in meta.items() if k not in (*META_COLUMNS, "task", "fps")})
    row.update({stats_column(f, stat): value for f, values in stats.items() for stat, value in _as_lists(values).items()})
    return row


def _info(rb: ReplayBuffer, fps: float, cameras: dict[str, tuple[int, int]], tasks: list[str], video: dict[str, Any],
          robot_type: str) -> dict[str, Any]:
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
        "total_episodes": rb.n_episodes, "total_frames": rb.n_steps, "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,  # LeRobot's limits
        "fps": int(fps) if fps.is_integer() else fps, "splits": {"train": f"0:{rb.n_episodes}"},
        "data_path": DATA_PATH, "video_path": VIDEO_PATH if cameras else None,
        "features": _features(cameras, fps, video),
    }


def export_lerobot(buffer: str | os.PathLike, out: str | os.PathLike, *, vcodec: str | None = None,
                   crf: int | None = None, pix_fmt: str = DEFAULT_PIX_FMT, robot_type: str = "unknown",
                   force: bool = False) -> tuple[dict[str, Any], list[str]]:
    """Our buffer as a LeRobotDataset v3.0 directory at `out`; returns its info.json and the keys
    left out (neither a camera nor part of state / action / timestamp). Videos are `vcodec` of
    VIDEO_ENCODERS (default: `default_vcodec`) at `crf` (default: the encoder's)."""
    pa = pyarrow_module()
    rb = ReplayBuffer.open(buffer, mode="r")
    lowdim = ["robot_eef_pose", "robot_gripper_pwm", "action", "timestamp"]
    missing = [k for k in lowdim if k not in rb]
    if missing or rb.n_episodes == 0:
        problem = f"missing keys {missing}" if missing else "no episodes"
        raise InteropError(f"{rb.name}: cannot export to LeRobot: {problem}")
    fps = _common_fps(rb)
    schema = rb.schema()
    cameras = {k: schema[k][0][:2] for k in rb.keys() if is_image_key(k)}
    for camera, (h, w) in cameras.items():
        check_frame_size(pix_fmt, h, w, f"{rb.name} {camera}")
    encoder = video_encoder(vcodec or default_vcodec(pix_fmt), pix_fmt)
    video = {"encoder": encoder, "crf": encoder.crf if crf is None else crf, "pix_fmt": pix_fmt}
    metas = rb.episode_metas()
    tasks = list(dict.fromkeys(m["task"] for m in metas))
    vec = pa.list_(pa.float32(), ACTION_DIM)
    data_schema = pa.schema([(STATE, vec), (ACTION, vec), ("timestamp", pa.float32()), (ABSOLUTE_TIMESTAMP, pa.float64()),
                             *((k, pa.int64()) for k in ("frame_index", "episode_index", "index", "task_index"))])
    stats = {**{name: FeatureStats(image=False) for name in data_schema.names},
             **{IMAGES + c: FeatureStats(image=True) for c in cameras}}
    episode_rows = []
    with staged_output(out, force, buffer) as tmp:
        data_path = fill_path(tmp, DATA_PATH, "data_path", chunk_index=0, file_index=0)
        data_path.parent.mkdir(parents=True)
        writer = pa.parquet.ParquetWriter(data_path, data_schema)
        videos = {c: LeRobotVideo(fill_path(tmp, VIDEO_PATH, "video_path", video_key=IMAGES + c, chunk_index=0,
                                            file_index=0), fps, **video) for c in cameras}
        try:
            for i, meta in enumerate(metas):
                ep, rows = rb.get_episode(i, keys=[*lowdim, *cameras]), rb.episode_slice(i)
                columns = _frame_columns(ep, rows, i, tasks.index(meta["task"]), fps)
                arrays = {k: pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), ACTION_DIM) if v.ndim == 2
                          else pa.array(v) for k, v in columns.items()}
                writer.write_table(pa.table(arrays, schema=data_schema))
                episode_stats = {key: stats[key].add(value) for key, value in columns.items()}
                spans = {}
                for camera, mp4 in videos.items():
                    episode_stats[IMAGES + camera] = stats[IMAGES + camera].add(ep[camera])
                    start = mp4.n_frames / fps
                    for image in ep[camera]:
                        mp4.append(image)
                    spans[IMAGES + camera] = (start, mp4.n_frames / fps)
                episode_rows.append(_episode_row(i, meta, rows, spans, episode_stats))
        except BaseException:
            for mp4 in videos.values():
                mp4.abort()
            raise
        finally:
            writer.close()
        for mp4 in videos.values():
            mp4.close()
        episodes_path = fill_path(tmp, EPISODES_PATH, "episodes path", chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True)
        columns = list(dict.fromkeys(k for row in episode_rows for k in row))
        pa.parquet.write_table(pa.table({k: [row.get(k) for row in episode_rows] for k in columns}), episodes_path)
        pa.parquet.write_table(_tasks_table(tasks), tmp / TASKS_PATH)
        info = _info(rb, fps, cameras, tasks, video, robot_type)
        (tmp / INFO_PATH).write_text(json.dumps(info, indent=4))
        (tmp / STATS_PATH).write_text(json.dumps({k: _as_lists(v.total()) for k, v in stats.items()}, indent=4))
    return info, [k for k in rb.keys() if k not in (*lowdim, *cameras)]
