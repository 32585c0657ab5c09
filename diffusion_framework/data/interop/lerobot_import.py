"""A LeRobotDataset v3.0 directory as a new ReplayBuffer (layout in `lerobot`)."""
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
from diffusion_framework.data.interop.lerobot import (ABSOLUTE_TIMESTAMP, ACTION, EPISODES_PATH, EXTRA_META, IMAGES,
                                                      INFO_PATH, META_COLUMNS, STATE, pyarrow_module)
from diffusion_framework.data.interop.video import VideoReader
from diffusion_framework.data.replay_buffer import is_image_key

# Our key -> candidate source expressions: the layout our export writes (see `_lerobot_mapping` for
# foreign camera names).
LEROBOT_DEFAULTS: dict[str, list[str]] = {
    "robot_eef_pose": [f"{STATE}[0:{POSE_DIM}]"],
    "robot_gripper_pwm": [f"{STATE}[{PWM}:{PWM + 1}]"],
    "action": [ACTION],
    **{camera: [IMAGES + camera] for camera in CAMERA_KEYS},
}


def _column(table: Any, key: str) -> np.ndarray:
    """A parquet column as numpy: (n,) for scalars, (n, k) for fixed or variable size lists."""
    pa = pyarrow_module()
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
    pa = pyarrow_module()
    if not path.is_file():
        raise InteropError(f"{path} does not exist")
    try:
        return pa.parquet.read_table(path)
    except pa.lib.ArrowException as exc:
        raise InteropError(f"{path}: not a readable parquet file ({exc})") from exc


def read_episodes_table(root: Path) -> list[dict[str, Any]]:
    """All rows of meta/episodes/*/*.parquet, by episode_index."""
    pa = pyarrow_module()
    files = sorted((root / "meta/episodes").glob("*/*.parquet"))
    if not files:
        expected = EPISODES_PATH.format(chunk_index=0, file_index=0)
        raise InteropError(f"{root / 'meta/episodes'}: no episode files; expected {expected}")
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
