"""LeRobotDataset v3.0: the layout both directions share (written and read with pyarrow and PyAV,
no `lerobot` dependency).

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

Export and import are `lerobot_export` and `lerobot_import`.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from diffusion_framework.common.optional import require
from diffusion_framework.data.interop.errors import InteropError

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


def pyarrow_module() -> Any:
    """pyarrow with its parquet submodule (which the callers use); a MissingExtraError if missing."""
    require("pyarrow.parquet", "lerobot", "LeRobot datasets")
    return require("pyarrow", "lerobot", "LeRobot datasets")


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
    try:
        inside = path.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a NUL byte
        inside = False
    if not inside:
        raise InteropError(f"{where} {template!r} gives {relative!r}, outside the dataset; expected a path inside {root}")
    return path
