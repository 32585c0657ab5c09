"""`python -m diffusion_framework.data view BUFFER --episode i [--save ep.rrd]`: an episode in rerun.

Both cameras, the robot state and the commanded action over time, on two timelines: `step` (the
episode's row) and `time` (its timestamps). For an evaluation trial (an eval dir's rollouts.zarr),
the action chunks the policy predicted are drawn too, one line per chunk beside the executed
action (`action/<name>/chunk_<k>`), from the trial's action log (trials/.../actions.npz).
Without --save the rerun viewer is spawned; with it the recording is written to an .rrd file
(open it later with `rerun ep.rrd`). Needs the `viewer` extra: pip install -e '.[viewer]'
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from diffusion_framework.common.optional import require
from diffusion_framework.data.action_log import ACTION_LOG, ActionLog
from diffusion_framework.data.episodes import ACTION_NAMES, POSE_NAMES, Episode, cameras_of, read_episode


def predicted_chunks(buffer: Path, index: int) -> ActionLog | None:
    """The action log of the evaluation trial that is episode `index` of `buffer` (an eval dir's
    rollouts.zarr, its trials under trials/), or None where the episode is no recorded trial."""
    for summary in sorted((Path(buffer).parent / "trials").glob("**/trial.json")):
        if json.loads(summary.read_text()).get("episode") == index and (summary.parent / ACTION_LOG).is_file():
            return ActionLog.read(summary.parent / ACTION_LOG)
    return None


def send_series(rec, path: str, steps: np.ndarray, times: np.ndarray, values: np.ndarray) -> None:
    """One line of scalars at rows `steps` (the `step` timeline) and `times` (the `time` timeline)."""
    import rerun as rr

    rec.send_columns(path, indexes=[rr.TimeColumn("step", sequence=steps), rr.TimeColumn("time", timestamp=times)],
                     columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))


def log_episode(rec, episode: Episode, cameras: list[str], chunks: ActionLog | None) -> None:
    """Log the episode into the rerun recording stream `rec`."""
    import rerun as rr

    data = episode.data
    rec.log("meta", rr.TextDocument(json.dumps(episode.meta, indent=2)), static=True)
    timestamps = data["timestamp"]
    for t, stamp in enumerate(timestamps):
        rec.set_time("step", sequence=t)
        rec.set_time("time", timestamp=float(stamp))
        for camera in cameras:
            rec.log(f"camera/{camera}", rr.Image(data[camera][t]))
    steps = np.arange(len(timestamps))
    for i, name in enumerate(POSE_NAMES):
        send_series(rec, f"state/{name}", steps, timestamps, data["robot_eef_pose"][:, i])
    send_series(rec, "state/gripper_pwm", steps, timestamps, data["robot_gripper_pwm"][:, 0])
    for i, name in enumerate(ACTION_NAMES):
        send_series(rec, f"action/{name}/executed", steps, timestamps, data["action"][:, i])
    if chunks is not None:
        log_chunks(rec, chunks, timestamps)


def log_chunks(rec, chunks: ActionLog, timestamps: np.ndarray) -> None:
    """Each predicted chunk as a line of its own per action dimension, beside the executed action,
    at the rows its actions were due (the row commanded at, or just after, the due time)."""
    for k, (actions, due) in enumerate(zip(chunks.action, chunks.action_time)):
        valid = np.isfinite(due)  # NaN pads a chunk shorter than the longest
        rows = np.searchsorted(timestamps, due[valid] - 1e-9)
        for i, name in enumerate(ACTION_NAMES):
            send_series(rec, f"action/{name}/chunk_{k:04d}", rows, due[valid], actions[valid, i])


def record_episode(buffer: Path, index: int, save: Path | None) -> None:
    """Episode `index` of `buffer` into `save` (.rrd), or to a spawned viewer when `save` is None."""
    import rerun as rr

    episode = read_episode(buffer, index)
    cameras = cameras_of(episode, buffer)
    rec = rr.RecordingStream("diffusion_framework", recording_id=f"{Path(buffer).resolve()}#{episode.index}")
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(save)
    else:
        rec.spawn()
    rec.send_recording_name(f"{Path(buffer).name} episode {episode.index}")
    log_episode(rec, episode, cameras, predicted_chunks(buffer, episode.index))
    rec.disconnect()  # flushes everything to the file or the viewer


def add_command(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("view", help="show an episode in the rerun viewer, or save it as an .rrd",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("buffer", type=Path, help="a replay buffer (.zarr), e.g. <eval dir>/rollouts.zarr")
    parser.add_argument("--episode", type=int, required=True, help="episode index (negative: from the end)")
    parser.add_argument("--save", type=Path, help="write the recording to this .rrd instead of spawning the viewer")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    require("rerun", "viewer", "`view`")  # a MissingExtraError is one line on stderr (see __main__)
    record_episode(args.buffer, args.episode, args.save)
    if args.save is not None:
        print(f"wrote {args.save} (open it with: rerun {args.save})")
    return 0
