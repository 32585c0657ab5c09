"""LeRobot's video files: written with the evaluation's Mp4Writer in LeRobot's settings, decoded in order."""
from __future__ import annotations

from pathlib import Path

import av
import numpy as np

from diffusion_framework.data.interop.errors import InteropError
from diffusion_framework.common.mp4 import Mp4Writer

VIDEO_CODEC = "libx264"       # H.264: decodable everywhere (LeRobot's own readers, browsers)
VIDEO_CODEC_NAME = "h264"     # as info.json's video.codec names it
# yuv444p keeps full colour resolution (mean error ~1 uint8 level at crf 10 on colourful 32x32 frames,
# ~5 with yuv420p); yuv420p is what browsers play (LeRobot's online visualiser) and needs even sizes.
PIX_FMTS = ("yuv444p", "yuv420p")
DEFAULT_CRF = 10              # x264 constant quality: 0 best, 23 x264's default, 51 worst


def check_frame_size(pix_fmt: str, height: int, width: int, what: str) -> None:
    """Whether frames of this size can be encoded in `pix_fmt`; `what` names them in the error."""
    if pix_fmt not in PIX_FMTS:
        raise InteropError(f"unknown pixel format {pix_fmt!r}; expected one of {PIX_FMTS}")
    if pix_fmt == "yuv420p" and (height % 2 or width % 2):
        raise InteropError(f"{what}: frames are {height}x{width}; yuv420p video needs even height and width (use yuv444p)")


def video_writer(path: Path, fps: float, crf: int = DEFAULT_CRF, pix_fmt: str = PIX_FMTS[0]) -> Mp4Writer:
    """The mp4 writer of a LeRobot video file: H.264 only, a key frame every 2 frames (fast seeking, as
    LeRobot writes them); frames are appended episode after episode."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return Mp4Writer(str(path), fps, crf=crf, pix_fmt=pix_fmt, keyframe_every=2, h264_only=True)


class VideoReader:
    """Frames of one mp4 by frame index (time * fps), decoded forward; going back reopens the file."""

    def __init__(self, path: Path, fps: float) -> None:
        if not path.is_file():
            raise InteropError(f"{path}: video file missing")
        self.path, self.fps = path, fps
        self._open()

    def _open(self) -> None:
        try:
            self._container = av.open(str(self.path))
        except av.error.FFmpegError as exc:
            raise InteropError(f"{self.path}: not a readable video ({exc})") from exc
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
