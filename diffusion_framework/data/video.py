"""`python -m diffusion_framework.data video BUFFER --episode i OUT.mp4`: an episode as one video to watch.

Both cameras side by side, scaled up (nearest neighbour, to at least `--min-height` pixels), above a
caption strip giving the step, the gripper's PWM and the episode's success. Encoded by the
evaluation's `Mp4Writer` (H.264, written atomically).
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Iterator

import numpy as np

from diffusion_framework.data.episodes import Episode, EpisodeViewError, cameras_of, frame_rate, read_episode, success_label
from diffusion_framework.common.mp4 import Mp4Writer

CAPTION_HEIGHT = 28
MIN_HEIGHT = 256


def scale_to(rgb: np.ndarray, height: int) -> np.ndarray:
    """`rgb` (H, W, 3) resized to `height` rows, nearest neighbour, keeping its aspect ratio."""
    import cv2

    h, w = rgb.shape[:2]
    return cv2.resize(rgb, (max(1, round(w * height / h)), height), interpolation=cv2.INTER_NEAREST)


def display_height(heights: list[int], min_height: int) -> int:
    """The tallest camera's height times the smallest whole factor that reaches `min_height`."""
    tallest = max(heights)
    return tallest * max(1, math.ceil(min_height / tallest))


def caption(width: int, text: str) -> np.ndarray:
    """A black strip `width` wide with `text` in white."""
    import cv2

    strip = np.zeros((CAPTION_HEIGHT, width, 3), np.uint8)
    cv2.putText(strip, text, (8, CAPTION_HEIGHT - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return strip


def composed_frames(episode: Episode, cameras: list[str], min_height: int = MIN_HEIGHT) -> Iterator[np.ndarray]:
    """The video's frames, one per step: the cameras side by side over their caption."""
    data = episode.data
    height = display_height([data[c].shape[1] for c in cameras], min_height)
    n = len(data[cameras[0]])
    outcome = success_label(episode.meta)
    for t in range(n):
        views = np.concatenate([scale_to(data[c][t], height) for c in cameras], axis=1)
        text = f"step {t}/{n - 1}"
        if "robot_gripper_pwm" in data:
            text += f"   gripper {float(data['robot_gripper_pwm'][t, 0]):.0f} us"
        yield np.concatenate([views, caption(views.shape[1], f"{text}   {outcome}")], axis=0)


def write_video(buffer: Path, index: int, out: Path, min_height: int = MIN_HEIGHT) -> int:
    """Write episode `index` of `buffer` to `out`; returns the number of frames."""
    if out.suffix != ".mp4":
        raise EpisodeViewError(f"video: the output {out} must end in .mp4")
    episode = read_episode(buffer, index)
    cameras = cameras_of(episode, buffer)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = Mp4Writer(str(out), frame_rate(episode))
    try:
        for frame in composed_frames(episode, cameras, min_height):
            writer.append(frame)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return writer.n_frames


def add_command(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("video", help="write an episode as an mp4 (both cameras, step, gripper, success)",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("buffer", type=Path, help="a replay buffer (.zarr), e.g. data/pick_place.zarr or "
                                                  "<eval dir>/rollouts.zarr")
    parser.add_argument("--episode", type=int, required=True, help="episode index (negative: from the end)")
    parser.add_argument("out", type=Path, help="the mp4 to write")
    parser.add_argument("--min-height", type=int, default=MIN_HEIGHT, help="scale the cameras up to at least this "
                                                                           f"many pixels high (default {MIN_HEIGHT})")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    n = write_video(args.buffer, args.episode, args.out, args.min_height)
    print(f"wrote {args.out} ({n} frames)")
    return 0
