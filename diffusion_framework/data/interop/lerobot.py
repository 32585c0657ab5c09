"""LeRobotDataset v3.0: the layout both directions share (written and read with pyarrow and PyAV,
no `lerobot` dependency).

Layout (LeRobot's own, one file of each kind)::

    meta/info.json                              codebase_version "v3.0", fps, features, path templates
    meta/stats.json                             per feature min / max / mean / std / count and the
                                                quantiles q01 q10 q50 q90 q99 (images: per channel, in [0, 1])
    meta/tasks.parquet                          task_index, task (pandas index "task", as LeRobot reads it)
    meta/episodes/chunk-000/file-000.parquet    one row per episode: length, tasks, where its rows and
                                                frames are (dataset_from/to_index, videos/<key>/from/to_timestamp),
                                                plus our metadata (operator, case, camera_setup, success,
                                                start_time, arranger, extra_meta as JSON), and the
                                                episode's own statistics as stats/<feature>/<stat>
    data/chunk-000/file-000.parquet             observation.state [7] = pose + gripper PWM, action [7],
                                                timestamp (frame_index / fps, episode relative, as LeRobot
                                                checks it), absolute_timestamp (ours, float64, as recorded),
                                                frame_index, episode_index, index, task_index
    videos/observation.images.<camera>/chunk-000/file-000.mp4   all episodes' frames: AV1 yuv420p as LeRobot
                                                writes them, or H.264 (yuv420p or yuv444p)

A feature's `names` in info.json say what its columns are: a list, or LeRobot's other spellings
({"motors": [...]}, {"axes": [...]}, {name: column}); `feature_names` reads them all.

Export and import are `lerobot_export` and `lerobot_import`.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from diffusion_framework.common.optional import require
from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.data.interop.importing import stays_inside

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
STATE, ACTION, IMAGES = "observation.state", "action", "observation.images."
ABSOLUTE_TIMESTAMP = "absolute_timestamp"
STATE_NAMES = ["x", "y", "z", "rx", "ry", "rz", "gripper_pwm"]   # what our export writes (names of both)
# The names that say a column is ours, per column of a pose (x y z, rotation vector) and of the gripper:
# ours (STATE_NAMES) and LeRobot's end-effector spellings (ee.x .. ee.wz, ee.gripper_pos; gripper.pos).
# A name is compared lower-case, without one prefix of NAME_PREFIXES and without a ".pos" suffix.
POSE_COLUMN_NAMES = (("x",), ("y",), ("z",), ("rx", "wx"), ("ry", "wy"), ("rz", "wz"))
GRIPPER_COLUMN_NAMES = ("gripper_pwm", "gripper_pos", "gripper")
NAME_PREFIXES = ("ee.", "eef.", "ee_", "eef_")
# LeRobot's statistics (compute_stats.DEFAULT_QUANTILES), besides min / max / mean / std / count.
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
STATS_PREFIX = "stats/"   # the episodes table's columns of each episode's statistics: stats/<feature>/<stat>
# Our episode metadata as episode columns (task lives in `tasks`, fps in info.json); the rest goes
# to `extra_meta` as one JSON object.
META_COLUMNS = ("operator", "case", "camera_setup", "success", "start_time", "arranger")
EXTRA_META = "extra_meta"


def pyarrow_module() -> Any:
    """pyarrow with its parquet submodule (which the callers use); a MissingExtraError if missing."""
    require("pyarrow.parquet", "lerobot", "LeRobot datasets")
    return require("pyarrow", "lerobot", "LeRobot datasets")


def stats_column(feature: str, stat: str) -> str:
    """The episodes table's column of one statistic of one feature (LeRobot's flatten_dict of "stats")."""
    return f"{STATS_PREFIX}{feature}/{stat}"


def feature_names(feature: Any) -> list[str] | None:
    """The names of a 1-D feature's columns as info.json gives them, in column order: a list, a dict
    of lists ({"motors": [...]}, {"axes": [...]}, concatenated) or a dict name -> column; None when
    there are none, or not one per column of the feature's shape."""
    if not isinstance(feature, dict):
        return None
    names, shape = feature.get("names"), feature.get("shape")
    if isinstance(names, dict) and names and all(isinstance(v, list) for v in names.values()):
        names = [n for group in names.values() for n in group]
    elif isinstance(names, dict) and names and all(type(v) is int for v in names.values()):
        names = sorted(names, key=names.get)
    if not isinstance(names, list) or not isinstance(shape, list) or len(shape) != 1 or len(names) != shape[0]:
        return None
    return [str(n) for n in names]


def _plain_name(name: str) -> str:
    name = name.strip().lower()
    name = next((name[len(p):] for p in NAME_PREFIXES if name.startswith(p)), name)
    return name[:-len(".pos")] if name.endswith(".pos") else name


def named_columns(names: list[str], wanted: tuple[tuple[str, ...], ...]) -> list[int] | None:
    """The column of each `wanted` entry (its accepted names), in that order; None unless each
    entry is named by exactly one column."""
    plain = [_plain_name(n) for n in names]
    columns = []
    for accepted in wanted:
        found = [i for i, name in enumerate(plain) if name in accepted]
        if len(found) != 1:
            return None
        columns.append(found[0])
    return columns


# A path template's one kind of field: {name} or {name:0Nd} (an integer, zero-padded to N <= 9 digits).
_FIELD = re.compile(r"\{([a-z_]+)(?::0([1-9])d)?\}")


def _field(match: re.Match, values: dict[str, int | str], where: str) -> str:
    name, width = match[1], match[2]
    if name not in values:
        raise InteropError(f"{where}: unknown field {match[0]!r}; expected one of {sorted(values)}")
    value = values[name]
    if width is None:
        return str(value)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise InteropError(f"{where}: {name} is {value!r}; expected a non-negative integer for {match[0]!r}")
    return str(value).zfill(int(width))


def fill_path(root: Path, template: Any, where: str, **values: int | str) -> Path:
    """The file a path template of info.json (data_path, video_path) names, inside the dataset `root`.

    The template is data, not a format string: its fields are only `{name}` and `{name:0Nd}` of
    `values`, the rest is plain text, and the path it gives must stay inside `root`, also through
    symlinks. `where` names the template in errors, e.g. "<root>/meta/info.json: data_path"."""
    if not isinstance(template, str):
        raise InteropError(f"{where} is {template!r}; expected a path template string")
    if re.search(r"[{}]", _FIELD.sub("", template)):
        raise InteropError(f"{where} {template!r} has an unsupported field; expected only {{name}} or "
                           f"{{name:0Nd}} (N <= 9) fields of {sorted(values)}")
    relative = _FIELD.sub(lambda m: _field(m, values, where), template)
    path = root / relative
    if not stays_inside(path, root):
        raise InteropError(f"{where} {template!r} gives {relative!r}, outside the dataset; expected a path inside {root}")
    return path
