"""Video files of other formats: LeRobot's pixel formats and decoding in order; Diffusion Policy's camera
recordings, decoded into one frame per replay-buffer step. (LeRobot's writer: lerobot_export.LeRobotVideo.)"""
from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import av
import numpy as np

from diffusion_framework.data.interop.errors import InteropError

# The pixel formats an export may ask for: yuv420p is what browsers (LeRobot's dataset viewer) and hardware
# decoders play, and needs even sizes; yuv444p keeps full colour resolution (H.264 only).
PIX_FMTS = ("yuv420p", "yuv444p")
# A frame at time t belongs to step floor(t * rate + STEP_EPS): a frame exactly at a step's time (up to
# rounding) is that step's, as in Diffusion Policy's get_accumulate_timestamp_idxs.
STEP_EPS = 1e-5


def check_frame_size(pix_fmt: str, height: int, width: int, what: str) -> None:
    """Whether frames of this size can be encoded in `pix_fmt`; `what` names them in the error."""
    if pix_fmt not in PIX_FMTS:
        raise InteropError(f"unknown pixel format {pix_fmt!r}; expected one of {PIX_FMTS}")
    if pix_fmt == "yuv420p" and (height % 2 or width % 2):
        raise InteropError(f"{what}: frames are {height}x{width}; yuv420p video needs even height and width (use yuv444p)")


def open_video(path: Path) -> av.container.InputContainer:
    """The container of the video file `path`; a file PyAV cannot open is refused, naming it."""
    try:
        return av.open(str(path))
    except av.error.FFmpegError as exc:
        raise InteropError(f"{path}: not a readable video ({exc})") from exc


def frames_at_steps(path: Path, n_steps: int, rate: float,
                    transform: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """One frame per step of an episode recorded at `rate` steps per second, as Diffusion Policy's
    read_video aligns them: step k gets the first frame at or after k / rate seconds into the video (a
    step without a frame of its own, one dropped, gets the next frame), passed through `transform`
    (RGB (H, W, 3) uint8 -> the stored frame). A video that ends before the last step is refused."""
    out, step, seen, seconds = None, 0, 0, 0.0
    with open_video(path) as container:
        try:
            for frame in container.decode(video=0):
                seen, seconds = seen + 1, frame.time
                if seconds is None:
                    raise InteropError(f"{path}: frame {seen - 1} has no time stamp; expected a video with frame times")
                last = min(math.floor(seconds * rate + STEP_EPS), n_steps - 1)
                if last < step:   # before the step's time, or a second frame within a step
                    continue
                image = transform(frame.to_ndarray(format="rgb24"))
                if out is None:
                    out = np.empty((n_steps, *image.shape), image.dtype)
                out[step:last + 1] = image
                step = last + 1
                if step == n_steps:
                    return out
        except av.error.FFmpegError as exc:
            raise InteropError(f"{path}: cannot decode frame {seen} ({exc})") from exc
    raise InteropError(f"{path}: its {seen} frames, up to {seconds:.3f} s, cover {step} of the episode's {n_steps} "
                       f"steps; expected a frame at or after each step's time, up to {(n_steps - 1) / rate:.3f} s "
                       f"({rate:g} steps per second)")


class VideoReader:
    """Frames of one mp4 by frame index (time * fps), decoded forward; going back reopens the file."""

    def __init__(self, path: Path, fps: float) -> None:
        if not path.is_file():
            raise InteropError(f"{path}: video file missing")
        self.path, self.fps = path, fps
        self._open()

    def _open(self) -> None:
        self._container = open_video(self.path)
        self._frames = self._container.decode(video=0)
        self._next = 0

    def take(self, start: int, count: int) -> np.ndarray:
        """Frames start .. start+count-1 as (count, H, W, 3) uint8."""
        if start < self._next:
            self._container.close()
            self._open()
        out = []
        try:
            for frame in self._frames:
                index = round(frame.time * self.fps) if frame.time is not None else self._next
                self._next = index + 1
                if index >= start:
                    out.append(frame.to_ndarray(format="rgb24"))
                if len(out) == count:
                    break
        except av.error.FFmpegError as exc:
            raise InteropError(f"{self.path}: cannot decode frame {self._next} ({exc})") from exc
        if len(out) < count:
            raise InteropError(f"{self.path}: expected frames {start}..{start + count - 1} "
                               f"(time {start / self.fps:.3f} s on), the video has {len(out)} of them")
        return np.stack(out)

    def close(self) -> None:
        self._container.close()
