"""Our buffer as a LeRobotDataset v3.0 directory (layout in `lerobot`)."""
from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from diffusion_framework.data.contract import ACTION_DIM
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.lerobot import (ABSOLUTE_TIMESTAMP, ACTION, CHUNKS_SIZE, CODEBASE_VERSION, DATA_PATH,
                                                      EPISODES_PATH, EXTRA_META, IMAGES, INFO_PATH, META_COLUMNS, STATE,
                                                      STATE_NAMES, STATS_PATH, TASKS_PATH, VIDEO_PATH, fill_path,
                                                      pyarrow_module)
from diffusion_framework.data.interop.staging import staged_output
from diffusion_framework.data.interop.video import DEFAULT_CRF, PIX_FMTS, VIDEO_CODEC_NAME, check_frame_size, video_writer
from diffusion_framework.data.replay_buffer import ReplayBuffer, is_image_key


class RunningStats:
    """min / max / mean / std / count over rows, accumulated batch by batch (float64 sums)."""

    def __init__(self) -> None:
        self.count, self.sum, self.sumsq, self.min, self.max = 0, 0.0, 0.0, None, None

    def add(self, rows: np.ndarray, axes: tuple[int, ...] = (0,)) -> None:
        rows = rows.astype(np.float64)
        self.count += int(np.prod([rows.shape[a] for a in axes]))
        self.sum = self.sum + rows.sum(axis=axes)
        self.sumsq = self.sumsq + np.square(rows).sum(axis=axes)
        lo, hi = rows.min(axis=axes), rows.max(axis=axes)
        self.min = lo if self.min is None else np.minimum(self.min, lo)
        self.max = hi if self.max is None else np.maximum(self.max, hi)

    def as_dict(self, shape: tuple[int, ...] | None = None) -> dict[str, Any]:
        mean = self.sum / self.count
        std = np.sqrt(np.maximum(self.sumsq / self.count - np.square(mean), 0.0))
        fit = (lambda v: np.reshape(v, shape).tolist()) if shape else (lambda v: np.atleast_1d(v).tolist())
        return {"min": fit(self.min), "max": fit(self.max), "mean": fit(mean), "std": fit(std), "count": [self.count]}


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


def _features(cameras: dict[str, tuple[int, int]], fps: float, pix_fmt: str) -> dict[str, Any]:
    features: dict[str, Any] = {
        STATE: {"dtype": "float32", "shape": [ACTION_DIM], "names": STATE_NAMES},
        ACTION: {"dtype": "float32", "shape": [ACTION_DIM], "names": STATE_NAMES},
    }
    for camera, (h, w) in cameras.items():
        features[IMAGES + camera] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": h, "video.width": w, "video.codec": VIDEO_CODEC_NAME, "video.pix_fmt": pix_fmt,
                     "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}}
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


def _episode_row(episode: int, meta: Mapping[str, Any], rows: slice,
                 video_spans: Mapping[str, tuple[float, float]]) -> dict[str, Any]:
    """One row of meta/episodes/*.parquet: where the episode is, and our metadata."""
    row: dict[str, Any] = {"episode_index": episode, "tasks": [meta["task"]], "length": rows.stop - rows.start,
                           "data/chunk_index": 0, "data/file_index": 0,
                           "dataset_from_index": rows.start, "dataset_to_index": rows.stop}
    for key, (start, stop) in video_spans.items():
        row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                    f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": stop})
    row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
    row.update({key: meta[key] for key in META_COLUMNS if key in meta})
    row[EXTRA_META] = json.dumps({k: v for k, v in meta.items() if k not in (*META_COLUMNS, "task", "fps")})
    return row


def _info(rb: ReplayBuffer, fps: float, cameras: dict[str, tuple[int, int]], tasks: list[str], pix_fmt: str,
          robot_type: str) -> dict[str, Any]:
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
        "total_episodes": rb.n_episodes, "total_frames": rb.n_steps, "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,  # LeRobot's limits
        "fps": int(fps) if fps.is_integer() else fps, "splits": {"train": f"0:{rb.n_episodes}"},
        "data_path": DATA_PATH, "video_path": VIDEO_PATH if cameras else None,
        "features": _features(cameras, fps, pix_fmt),
    }


def export_lerobot(buffer: str | os.PathLike, out: str | os.PathLike, *, crf: int = DEFAULT_CRF,
                   pix_fmt: str = PIX_FMTS[0], robot_type: str = "unknown",
                   force: bool = False) -> tuple[dict[str, Any], list[str]]:
    """Our buffer as a LeRobotDataset v3.0 directory at `out`; returns its info.json and the keys
    left out (neither a camera nor part of state / action / timestamp)."""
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
    metas = rb.episode_metas()
    tasks = list(dict.fromkeys(m["task"] for m in metas))
    vec = pa.list_(pa.float32(), ACTION_DIM)
    data_schema = pa.schema([(STATE, vec), (ACTION, vec), ("timestamp", pa.float32()), (ABSOLUTE_TIMESTAMP, pa.float64()),
                             *((k, pa.int64()) for k in ("frame_index", "episode_index", "index", "task_index"))])
    stats = {**{name: RunningStats() for name in data_schema.names}, **{IMAGES + c: RunningStats() for c in cameras}}
    episode_rows = []
    with staged_output(out, force, buffer) as tmp:
        data_path = fill_path(tmp, DATA_PATH, "data_path", chunk_index=0, file_index=0)
        data_path.parent.mkdir(parents=True)
        writer = pa.parquet.ParquetWriter(data_path, data_schema)
        videos = {c: video_writer(fill_path(tmp, VIDEO_PATH, "video_path", video_key=IMAGES + c, chunk_index=0,
                                            file_index=0), fps, crf, pix_fmt) for c in cameras}
        try:
            for i, meta in enumerate(metas):
                ep, rows = rb.get_episode(i, keys=[*lowdim, *cameras]), rb.episode_slice(i)
                columns = _frame_columns(ep, rows, i, tasks.index(meta["task"]), fps)
                arrays = {k: pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), ACTION_DIM) if v.ndim == 2
                          else pa.array(v) for k, v in columns.items()}
                writer.write_table(pa.table(arrays, schema=data_schema))
                for key, value in columns.items():
                    stats[key].add(value)
                spans = {}
                for camera, video in videos.items():
                    stats[IMAGES + camera].add(ep[camera] / 255.0, axes=(0, 1, 2))   # per channel, in [0, 1]
                    start = video.n_frames / fps
                    for image in ep[camera]:
                        video.append(image)
                    spans[IMAGES + camera] = (start, video.n_frames / fps)
                episode_rows.append(_episode_row(i, meta, rows, spans))
        finally:
            writer.close()
            for video in videos.values():
                video.close()
        episodes_path = fill_path(tmp, EPISODES_PATH, "episodes path", chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True)
        columns = list(dict.fromkeys(k for row in episode_rows for k in row))
        pa.parquet.write_table(pa.table({k: [row.get(k) for row in episode_rows] for k in columns}), episodes_path)
        pa.parquet.write_table(_tasks_table(tasks), tmp / TASKS_PATH)
        info = _info(rb, fps, cameras, tasks, pix_fmt, robot_type)
        (tmp / INFO_PATH).write_text(json.dumps(info, indent=4))
        (tmp / STATS_PATH).write_text(json.dumps(
            {k: v.as_dict((3, 1, 1) if k.startswith(IMAGES) else None) for k, v in stats.items()}, indent=4))
    return info, [k for k in rb.keys() if k not in (*lowdim, *cameras)]
