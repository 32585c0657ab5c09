"""A LeRobotDataset v3.0 directory as a new ReplayBuffer (layout in `lerobot`)."""
from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from diffusion_framework.data.contract import ACTION_DIM, CAMERA_KEYS, POSE_DIM, PWM
from diffusion_framework.data.interop import keymap
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.importing import ImportReport, write_buffer
from diffusion_framework.data.interop.lerobot import (ABSOLUTE_TIMESTAMP, ACTION, EPISODES_PATH, EXTRA_META,
                                                      GRIPPER_COLUMN_NAMES, IMAGES, INFO_PATH, META_COLUMNS,
                                                      NAME_PREFIXES, POSE_COLUMN_NAMES, STATE, STATE_NAMES, STATS_PREFIX,
                                                      feature_names, fill_path, named_columns, pyarrow_module)
from diffusion_framework.data.interop.video import VideoReader
from diffusion_framework.data.replay_buffer import is_image_key

EPISODES_DIR = "meta/episodes"   # its chunk-*/file-*.parquet: one row per episode
# Our camera -> candidate source expressions: the layout our export writes (see `_lerobot_mapping` for
# foreign camera names).
LEROBOT_DEFAULTS: dict[str, list[str]] = {camera: [IMAGES + camera] for camera in CAMERA_KEYS}
# Our key -> the feature and the columns it takes, found by the feature's names (`named_columns`).
NAMED_TARGETS: dict[str, tuple[str, tuple[tuple[str, ...], ...]]] = {
    "robot_eef_pose": (STATE, POSE_COLUMN_NAMES),
    "robot_gripper_pwm": (STATE, (GRIPPER_COLUMN_NAMES,)),
    "action": (ACTION, (*POSE_COLUMN_NAMES, GRIPPER_COLUMN_NAMES)),
}
# The --map each named target would take if its feature were laid out as ours (the error's example).
NAMED_EXAMPLES = {"robot_eef_pose": f"{STATE}[0:{POSE_DIM}]", "robot_gripper_pwm": f"{STATE}[{PWM}:{PWM + 1}]",
                  "action": f"{ACTION}[0:{ACTION_DIM}]"}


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
    if not isinstance(info, dict):
        raise InteropError(f"{path}: holds a {type(info).__name__}; expected a JSON object")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise InteropError(f"{path}: codebase_version is {version!r}; expected 'v3.x' (convert older datasets with "
                           "lerobot's convert_dataset_v21_to_v30 first)")
    missing = [k for k in ("fps", "features", "data_path") if k not in info]
    if missing:
        raise InteropError(f"{path}: missing {missing}; a v3 info.json has fps, features, data_path (and video_path)")
    fps, features = info["fps"], info["features"]
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not 0 < fps < math.inf:
        raise InteropError(f"{path}: fps is {fps!r}; expected a positive number")
    if not isinstance(features, dict) or not all(isinstance(f, dict) for f in features.values()):
        raise InteropError(f"{path}: features must be an object of feature name -> description object")
    return info


def _read_parquet(path: Path) -> Any:
    pa = pyarrow_module()
    if not path.is_file():
        raise InteropError(f"{path} does not exist")
    try:
        return pa.parquet.read_table(path)
    except pa.lib.ArrowException as exc:
        raise InteropError(f"{path}: not a readable parquet file ({exc})") from exc


def _count(row: Mapping[str, Any], column: str, where: Path) -> int:
    """row[column] of the episode table, checked to be an integer >= 0 (an index or a length)."""
    value = row.get(column)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise InteropError(f"{where}: episode {row.get('episode_index')!r} has {column} {value!r}; "
                           "expected an integer >= 0")
    return value


def read_episodes_table(root: Path) -> list[dict[str, Any]]:
    """All rows of meta/episodes/*/*.parquet, by episode_index, each episode once."""
    pa = pyarrow_module()
    where = root / EPISODES_DIR
    files = sorted(where.glob("*/*.parquet"))
    if not files:
        expected = fill_path(root, EPISODES_PATH, "episodes", chunk_index=0, file_index=0)
        raise InteropError(f"{where}: no episode files; expected {expected}")
    table = pa.concat_tables([_read_parquet(f) for f in files], promote_options="default")
    table = table.select([c for c in table.column_names if not c.startswith(STATS_PREFIX)])
    rows = table.to_pylist()   # without the episodes' statistics, which the import does not use
    for key in ("episode_index", "length", "data/chunk_index", "data/file_index"):
        if key not in rows[0]:
            raise InteropError(f"{files[0]}: no column {key!r}; expected LeRobot v3 episode columns "
                               "(episode_index, length, tasks, data/chunk_index, data/file_index, ...)")
    for row in rows:
        _count(row, "length", where)
    counts = Counter(_count(row, "episode_index", where) for row in rows)
    repeated = sorted(i for i, n in counts.items() if n > 1)
    if repeated:
        raise InteropError(f"{where}: episode_index {repeated[0]} appears {counts[repeated[0]]} times; "
                           "expected each episode once")
    return sorted(rows, key=lambda r: r["episode_index"])


def _named(features: Mapping[str, Any], key: str, limit: int = 16) -> str:
    """What `key`'s names are, for an error: 'observation.state is named [...]' (the first `limit`)."""
    names = feature_names(features.get(key))
    if names is not None:
        shown = ", ".join(map(repr, names[:limit])) + ("" if len(names) <= limit else f", ... ({len(names)} names)")
        return f"{key} is named [{shown}]"
    if not isinstance(features.get(key), dict):
        return f"{key} is not a feature"
    raw, shape = features[key].get("names"), features[key].get("shape")
    if raw is None:
        return f"{key} has no names and shape {shape!r}"
    return f"{key} has names {repr(raw)[:200]}, not one per column of its shape {shape!r}"


def _names_or_ours(features: Mapping[str, Any], key: str, report: ImportReport) -> list[str] | None:
    """`key`'s column names; a feature without any, of our width, is taken as laid out as ours
    (STATE_NAMES, reported); None where its names are not one per column."""
    feature = features.get(key)
    names = feature_names(feature)
    if names is None and isinstance(feature, dict) and feature.get("names") is None \
            and feature.get("shape") == [len(STATE_NAMES)]:
        report.note(f"{key} has no names: read as ours, {' '.join(STATE_NAMES)} (--map {key} otherwise)")
        return STATE_NAMES
    return names


def _named_defaults(features: Mapping[str, Any], overrides: Mapping[str, keymap.Expression | None],
                    where: str, report: ImportReport) -> dict[str, list[str]]:
    """Our state / action keys (those without a --map) from the columns their features' names say
    are ours; refused, in one line naming the names found and the --map to give instead, where the
    names do not say it (joint angles, Euler angles, deltas; no names for other than 7 columns)."""
    defaults, unsaid = {}, []
    for target, (feature, wanted) in NAMED_TARGETS.items():
        if target in overrides:
            continue
        names = _names_or_ours(features, feature, report)
        columns = named_columns(names, wanted) if names is not None else None
        if columns is None:
            unsaid.append(target)
        else:
            defaults[target] = [keymap.columns_expression(feature, columns)]
    if unsaid:
        found = "; ".join(_named(features, f) for f in dict.fromkeys(NAMED_TARGETS[t][0] for t in unsaid))
        pose = " ".join("|".join(n) for n in POSE_COLUMN_NAMES)
        example = " ".join(f"--map {t}={NAMED_EXAMPLES[t]}" for t in unsaid)
        raise InteropError(f"{where}/{INFO_PATH}: {found}; these names do not say which columns are our "
                           f"{', '.join(unsaid)} (pose {pose} and gripper {'|'.join(GRIPPER_COLUMN_NAMES)}, "
                           f"optionally prefixed {'/'.join(NAME_PREFIXES)}); say which with --map, e.g. {example}")
    return defaults


def _lerobot_mapping(info: dict[str, Any], overrides: Mapping[str, keymap.Expression | None], where: str,
                     report: ImportReport) -> dict[str, keymap.Expression]:
    features = info["features"]
    defaults = {**_named_defaults(features, overrides, where, report), **LEROBOT_DEFAULTS}
    videos = sorted(k for k, f in features.items() if f.get("dtype") == "video")
    if videos and not any(IMAGES + c in videos for c in CAMERA_KEYS):  # a foreign dataset: cameras in name order
        defaults.update({f"camera_{i}": [key] for i, key in enumerate(videos)})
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


def _video_location(row: Mapping[str, Any], key: str, fps: float, where: Path) -> tuple[int, int, int]:
    """(chunk_index, file_index, first frame) of one episode's frames of video `key`."""
    columns = [f"videos/{key}/{c}" for c in ("chunk_index", "file_index", "from_timestamp")]
    missing = [c for c in columns if row.get(c) is None]
    if missing:
        raise InteropError(f"{where}: episode {row['episode_index']} has no {missing}; "
                           "expected where its frames are in each video file")
    start = row[columns[2]]
    if not isinstance(start, (int, float)) or not 0 <= start < math.inf:
        raise InteropError(f"{where}: episode {row['episode_index']} has {columns[2]} {start!r}; "
                           "expected a time >= 0 (seconds into its video file)")
    return _count(row, columns[0], where), _count(row, columns[1], where), round(start * fps)


def check_video_spans(rows: list[dict[str, Any]], keys: list[str], fps: float, where: Path) -> None:
    """Each episode's frames of each video `keys` its own: no two episodes' spans (first frame,
    length) overlap in one video file, or one episode would get another's frames."""
    for key in keys:
        spans = sorted((*_video_location(row, key, fps, where), _count(row, "length", where), row["episode_index"])
                       for row in rows)
        for (chunk, file, start, n, i), (chunk_b, file_b, start_b, n_b, i_b) in zip(spans, spans[1:]):
            if (chunk, file) == (chunk_b, file_b) and start_b < start + n:
                shared = f"{start_b}..{min(start + n, start_b + n_b) - 1}"
                raise InteropError(f"{where}: episodes {i} and {i_b} share frames {shared} of {key} (chunk {chunk}, "
                                   f"file {file}); expected each episode's own frames (videos/{key}/from_timestamp "
                                   "and length)")


def _data_file(root: Path, info: dict[str, Any], row: Mapping[str, Any]) -> Path:
    """The parquet file holding an episode's rows: info.json's data_path, filled from its row."""
    where = root / EPISODES_DIR
    return fill_path(root, info["data_path"], f"{root / INFO_PATH}: data_path",
                     chunk_index=_count(row, "data/chunk_index", where), file_index=_count(row, "data/file_index", where))


def _video_file(root: Path, info: dict[str, Any], row: Mapping[str, Any], key: str) -> tuple[Path, int]:
    """The mp4 file holding an episode's frames of video `key` (info.json's video_path, filled from
    its row) and the episode's first frame in it."""
    chunk, file, start = _video_location(row, key, float(info["fps"]), root / EPISODES_DIR)
    path = fill_path(root, info.get("video_path"), f"{root / INFO_PATH}: video_path",
                     video_key=key, chunk_index=chunk, file_index=file)
    return path, start


def read_lerobot_episodes(root: Path, info: dict[str, Any], mapping: dict[str, keymap.Expression],
                          report: ImportReport) -> Iterator[tuple[dict[str, np.ndarray], dict[str, Any]]]:
    """(data, meta) per episode of a LeRobot v3 dataset, mapped to our keys."""
    fps = float(info["fps"])
    episodes = read_episodes_table(root)
    check_video_spans(episodes, [e[0].key for t, e in mapping.items() if is_image_key(t)], fps, root / EPISODES_DIR)
    tables: dict[Path, Any] = {}
    readers: dict[str, VideoReader] = {}
    try:
        for row in episodes:
            i, n = row["episode_index"], row["length"]
            path = _data_file(root, info, row)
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
                    video, start = _video_file(root, info, row, key)
                    if key not in readers or readers[key].path != video:
                        if key in readers:
                            readers[key].close()
                        readers[key] = VideoReader(video, fps)
                    data[target] = readers[key].take(start, n)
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
