"""LeRobotDataset v3.0 in and out, written and read with pyarrow and PyAV (no `lerobot` dependency).

Layout (LeRobot's own, one file of each kind)::

    meta/info.json                              codebase_version "v3.0", fps, features, path templates
    meta/stats.json                             per feature min / max / mean / std / count
    meta/tasks.parquet                          task_index, task (pandas index "task", as LeRobot reads it)
    meta/episodes/chunk-000/file-000.parquet    one row per episode: length, tasks, where its rows and
                                                frames are (dataset_from/to_index, videos/<key>/from/to_timestamp),
                                                plus our metadata (operator, case, camera_setup, success,
                                                start_time, arranger, extra_meta as JSON)
    data/chunk-000/file-000.parquet             observation.state [7] = pose + gripper PWM, action [7],
                                                timestamp (frame_index / fps, episode relative, as LeRobot
                                                checks it), absolute_timestamp (ours, float64, as recorded),
                                                frame_index, episode_index, index, task_index
    videos/observation.images.<camera>/chunk-000/file-000.mp4   all episodes' frames, H.264 (yuv444p or yuv420p)
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from diffusion_framework.data.contract import ACTION_DIM, CAMERA_KEYS, POSE_DIM, PWM
from diffusion_framework.data.interop import keymap
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.importing import ImportReport, write_buffer
from diffusion_framework.data.interop.staging import staged_output
from diffusion_framework.data.interop.video import (DEFAULT_CRF, PIX_FMTS, VIDEO_CODEC_NAME, VideoReader, VideoWriter,
                                                    check_frame_size)
from diffusion_framework.data.replay_buffer import ReplayBuffer, is_image_key

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
STATE, ACTION, IMAGES = "observation.state", "action", "observation.images."
ABSOLUTE_TIMESTAMP = "absolute_timestamp"
STATE_NAMES = ["x", "y", "z", "rx", "ry", "rz", "gripper_pwm"]
# Our episode metadata as episode columns (task lives in `tasks`, fps in info.json); the rest goes
# to `extra_meta` as one JSON object.
META_COLUMNS = ("operator", "case", "camera_setup", "success", "start_time", "arranger")
EXTRA_META = "extra_meta"
LEROBOT_DEFAULTS: dict[str, list[str]] = {
    "robot_eef_pose": [f"{STATE}[0:{POSE_DIM}]"],
    "robot_gripper_pwm": [f"{STATE}[{PWM}:{PWM + 1}]"],
    "action": [ACTION],
    **{camera: [IMAGES + camera] for camera in CAMERA_KEYS},
}


def _pyarrow() -> Any:
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401 - the submodule the callers use
    except ImportError as exc:  # pragma: no cover - pyarrow is in the `lerobot` extra
        raise ImportError("LeRobot datasets need pyarrow: pip install -e '.[lerobot]'") from exc
    return pyarrow


# ---------------------------------------------------------------------- statistics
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


# ---------------------------------------------------------------------- export
def _tasks_table(tasks: list[str]) -> Any:
    """meta/tasks.parquet: columns task_index, task, with pandas metadata naming `task` the index
    (LeRobot reads the file with pandas and looks tasks up by that index)."""
    pa = _pyarrow()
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


def _frame_columns(ep: dict[str, np.ndarray], rows: slice, episode: int, task_index: int, fps: float) -> dict[str, np.ndarray]:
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


def _episode_row(episode: int, meta: Mapping[str, Any], rows: slice, video_spans: Mapping[str, tuple[float, float]]) -> dict[str, Any]:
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
    pa = _pyarrow()
    rb = ReplayBuffer.open(buffer, mode="r")
    lowdim = ["robot_eef_pose", "robot_gripper_pwm", "action", "timestamp"]
    missing = [k for k in lowdim if k not in rb]
    if missing or rb.n_episodes == 0:
        raise InteropError(f"{rb.name}: cannot export to LeRobot: " + (f"missing keys {missing}" if missing else "no episodes"))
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
    with staged_output(out, force) as tmp:
        data_path = tmp / DATA_PATH.format(chunk_index=0, file_index=0)
        data_path.parent.mkdir(parents=True)
        writer = pa.parquet.ParquetWriter(data_path, data_schema)
        videos = {c: VideoWriter(tmp / VIDEO_PATH.format(video_key=IMAGES + c, chunk_index=0, file_index=0),
                                 fps, h, w, crf, pix_fmt) for c, (h, w) in cameras.items()}
        try:
            for i, meta in enumerate(metas):
                ep, rows = rb.get_episode(i, keys=[*lowdim, *cameras]), rb.episode_slice(i)
                columns = _frame_columns(ep, rows, i, tasks.index(meta["task"]), fps)
                writer.write_table(pa.table({k: pa.FixedSizeListArray.from_arrays(pa.array(v.ravel()), ACTION_DIM)
                                             if v.ndim == 2 else pa.array(v) for k, v in columns.items()}, schema=data_schema))
                for key, value in columns.items():
                    stats[key].add(value)
                spans = {}
                for camera, video in videos.items():
                    stats[IMAGES + camera].add(ep[camera] / 255.0, axes=(0, 1, 2))   # per channel, in [0, 1]
                    start = video.frames / fps
                    video.write(ep[camera])
                    spans[IMAGES + camera] = (start, video.frames / fps)
                episode_rows.append(_episode_row(i, meta, rows, spans))
        finally:
            writer.close()
            for video in videos.values():
                video.close()
        episodes_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True)
        columns = list(dict.fromkeys(k for row in episode_rows for k in row))
        pa.parquet.write_table(pa.table({k: [row.get(k) for row in episode_rows] for k in columns}), episodes_path)
        pa.parquet.write_table(_tasks_table(tasks), tmp / TASKS_PATH)
        info = _info(rb, fps, cameras, tasks, pix_fmt, robot_type)
        (tmp / INFO_PATH).write_text(json.dumps(info, indent=4))
        (tmp / STATS_PATH).write_text(json.dumps(
            {k: v.as_dict((3, 1, 1) if k.startswith(IMAGES) else None) for k, v in stats.items()}, indent=4))
    return info, [k for k in rb.keys() if k not in (*lowdim, *cameras)]


# ---------------------------------------------------------------------- import
def _column(table: Any, key: str) -> np.ndarray:
    """A parquet column as numpy: (n,) for scalars, (n, k) for fixed or variable size lists."""
    pa = _pyarrow()
    column = table.column(key).combine_chunks()
    if pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type) or pa.types.is_large_list(column.type):
        return column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), -1)
    return column.to_numpy(zero_copy_only=False)


def read_info(root: Path) -> dict[str, Any]:
    """meta/info.json, checked for a v3 dataset with the fields the import needs."""
    path = root / INFO_PATH
    if not path.is_file():
        raise InteropError(f"{path} does not exist; expected a LeRobotDataset v3 directory with meta/info.json")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InteropError(f"{path}: not valid JSON ({exc})") from exc
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise InteropError(f"{path}: codebase_version is {version!r}; expected 'v3.x' (convert older datasets with "
                           "lerobot's convert_dataset_v21_to_v30 first)")
    missing = [k for k in ("fps", "features", "data_path") if k not in info]
    if missing:
        raise InteropError(f"{path}: missing {missing}; a v3 info.json has fps, features, data_path (and video_path)")
    return info


def _read_parquet(path: Path) -> Any:
    pa = _pyarrow()
    if not path.is_file():
        raise InteropError(f"{path} does not exist")
    try:
        return pa.parquet.read_table(path)
    except pa.lib.ArrowException as exc:
        raise InteropError(f"{path}: not a readable parquet file ({exc})") from exc


def read_episodes_table(root: Path) -> list[dict[str, Any]]:
    """All rows of meta/episodes/*/*.parquet, by episode_index."""
    pa = _pyarrow()
    files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    if not files:
        raise InteropError(f"{root / 'meta/episodes'}: no episode files; expected {EPISODES_PATH.format(chunk_index=0, file_index=0)}")
    rows = pa.concat_tables([_read_parquet(f) for f in files], promote_options="default").to_pylist()
    for key in ("episode_index", "length", "data/chunk_index", "data/file_index"):
        if key not in rows[0]:
            raise InteropError(f"{files[0]}: no column {key!r}; expected LeRobot v3 episode columns "
                               "(episode_index, length, tasks, data/chunk_index, data/file_index, ...)")
    return sorted(rows, key=lambda r: r["episode_index"])


def _lerobot_mapping(info: dict[str, Any], overrides: Mapping[str, keymap.Expression | None], where: str,
                     report: ImportReport) -> dict[str, keymap.Expression]:
    features = info["features"]
    defaults = dict(LEROBOT_DEFAULTS)
    videos = sorted(k for k, f in features.items() if f.get("dtype") == "video")
    if videos and not any(IMAGES + c in videos for c in CAMERA_KEYS):  # a foreign dataset: cameras in name order
        defaults.update({f"camera_{i}": [key] for i, key in enumerate(videos)})
    state_shape = features.get(STATE, {}).get("shape")
    if state_shape != [ACTION_DIM] and not {"robot_eef_pose", "robot_gripper_pwm"} <= set(overrides):
        raise InteropError(f"{where}: {STATE} has shape {state_shape}; the default mapping expects 7 columns "
                           "(x y z, rotation vector, gripper); map yours, e.g. --map robot_eef_pose=observation.state[0:6] "
                           "--map robot_gripper_pwm=observation.state[6:7]")
    mapping = keymap.resolve(defaults, overrides, features, where)
    images = [k for k, f in features.items() if f.get("dtype") == "image"]
    bad = [f"{t} <- {e[0]}" for t, e in mapping.items() if is_image_key(t) and (len(e) > 1 or e[0].key not in videos)]
    if bad:
        raise InteropError(f"{where}: cameras must map to one video feature ({', '.join(bad)}); video features: {videos}"
                           + (f"; image (PNG) features {images} are not supported" if images else ""))
    report.note(f"keys: {keymap.describe(mapping)}")
    skipped = sorted(set(features) - {s.key for e in mapping.values() for s in e}
                     - {"timestamp", ABSOLUTE_TIMESTAMP, "frame_index", "episode_index", "index", "task_index"})
    if skipped:
        report.note(f"features not imported (add them with --map TARGET=FEATURE): {', '.join(skipped)}")
    return mapping


def _episode_meta(row: Mapping[str, Any]) -> dict[str, Any]:
    meta = json.loads(row[EXTRA_META]) if row.get(EXTRA_META) else {}
    meta.update({k: row[k] for k in META_COLUMNS if row.get(k) is not None})
    if row.get("tasks"):
        meta["task"] = " | ".join(row["tasks"])
    return meta


def _video_location(row: Mapping[str, Any], key: str, root: Path) -> tuple[int, int, float]:
    """(chunk_index, file_index, from_timestamp) of one episode's frames of video `key`."""
    columns = [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp")]
    missing = [c for c in columns if row.get(c) is None]
    if missing:
        raise InteropError(f"{root / 'meta/episodes'}: episode {row['episode_index']} has no {missing}; "
                           "expected where its frames are in each video file")
    return int(row[columns[0]]), int(row[columns[1]]), float(row[columns[2]])


def read_lerobot_episodes(root: Path, info: dict[str, Any], mapping: dict[str, keymap.Expression],
                          report: ImportReport) -> Iterator[tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """(data, meta) per episode of a LeRobot v3 dataset, mapped to our keys."""
    fps = float(info["fps"])
    tables: dict[Path, Any] = {}
    readers: dict[str, VideoReader] = {}
    try:
        for row in read_episodes_table(root):
            i, n = row["episode_index"], row["length"]
            path = root / info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
            if path not in tables:
                tables.clear()  # episodes come in file order: keep one data file in memory
                tables[path] = _read_parquet(path)
            table = tables[path]
            if "episode_index" not in table.column_names:
                raise InteropError(f"{path}: no column 'episode_index'")
            rows = np.flatnonzero(_column(table, "episode_index") == i)
            if len(rows) != n:
                raise InteropError(f"{path}: episode {i} has {len(rows)} rows; meta/episodes says length {n}")
            episode = table.take(rows)
            order = np.argsort(_column(episode, "frame_index")) if "frame_index" in episode.column_names else np.arange(n)
            columns: dict[str, np.ndarray] = {}

            def read(key: str) -> np.ndarray:
                if key not in columns:
                    if key not in episode.column_names:
                        raise InteropError(f"{path}: no column {key!r}; its columns are {episode.column_names}")
                    columns[key] = _column(episode, key)[order]
                return columns[key]

            data, meta = {}, _episode_meta(row)
            for target, expression in mapping.items():
                if is_image_key(target):
                    key = expression[0].key
                    chunk, file, start = _video_location(row, key, root)
                    video = root / info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
                    if key not in readers or readers[key].path != video:
                        if key in readers:
                            readers[key].close()
                        readers[key] = VideoReader(video, fps)
                    data[target] = readers[key].take(round(start * fps), n)
                else:
                    data[target] = keymap.gather(expression, read)
            if ABSOLUTE_TIMESTAMP in episode.column_names:
                data["timestamp"] = read(ABSOLUTE_TIMESTAMP).astype(np.float64)
            elif "timestamp" in episode.column_names:
                data["timestamp"] = meta.get("start_time", 0.0) + read("timestamp").astype(np.float64)
                report.note("timestamp = start_time (0 if unknown) + the dataset's episode-relative timestamp")
            meta.setdefault("fps", fps)
            meta["imported_from"] = {"source": str(root), "format": f"LeRobotDataset {info['codebase_version']}",
                                     "episode": i, "notes": list(report.notes)}
            yield data, meta
    finally:
        for reader in readers.values():
            reader.close()


def import_lerobot(src: str | os.PathLike, out: str | os.PathLike, *, overrides: Mapping[str, keymap.Expression | None],
                   meta: Mapping[str, Any], force: bool = False, image_compressor: str = "lz4") -> ImportReport:
    """A LeRobotDataset v3 directory at `src` as a new ReplayBuffer at `out`."""
    root = Path(src)
    info = read_info(root)
    report = ImportReport(out=str(out))
    mapping = _lerobot_mapping(info, overrides, str(root), report)
    return write_buffer(out, read_lerobot_episodes(root, info, mapping, report), source=str(root), report=report,
                        overrides=meta, fps=None, force=force, image_compressor=image_compressor)
