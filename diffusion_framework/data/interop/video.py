"""RGB frames to and from mp4 files with PyAV: one encoder per file, frames decoded in order."""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from diffusion_framework.data.interop.errors import InteropError

VIDEO_CODEC = "libx264"       # H.264: decodable everywhere (LeRobot's own readers, browsers)
VIDEO_CODEC_NAME = "h264"     # as info.json's video.codec names it
# yuv444p keeps full colour resolution (mean error ~1 uint8 level at crf 10 on colourful 32x32 frames,
# ~5 with yuv420p); yuv420p is what browsers play (LeRobot's online visualiser) and needs even sizes.
PIX_FMTS = ("yuv444p", "yuv420p")
DEFAULT_CRF = 10              # x264 constant quality: 0 best, 23 x264's default, 51 worst


def frame_rate(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


def check_frame_size(pix_fmt: str, height: int, width: int, what: str) -> None:
    """Whether frames of this size can be encoded in `pix_fmt`; `what` names them in the error."""
    if pix_fmt not in PIX_FMTS:
        raise InteropError(f"unknown pixel format {pix_fmt!r}; expected one of {PIX_FMTS}")
    if pix_fmt == "yuv420p" and (height % 2 or width % 2):
        raise InteropError(f"{what}: frames are {height}x{width}; yuv420p video needs even height and width (use yuv444p)")


class VideoWriter:
    """Frames appended episode after episode to one mp4; frame i has pts i (time i / fps)."""

    def __init__(self, path: Path, fps: float, height: int, width: int, crf: int = DEFAULT_CRF,
                 pix_fmt: str = PIX_FMTS[0]) -> None:
        check_frame_size(pix_fmt, height, width, str(path))
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.frames = 0
        self._container = av.open(str(path), mode="w")
        rate = frame_rate(fps)
        self._stream = self._container.add_stream(VIDEO_CODEC, rate=rate)
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, pix_fmt
        self._stream.time_base = 1 / rate
        self._stream.options = {"crf": str(crf), "g": "2"}   # a key frame every 2 frames: fast seeking, as LeRobot does

    def write(self, frames: np.ndarray) -> None:
        for image in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            self._container.mux(self._stream.encode(frame))
            self.frames += 1

    def close(self) -> None:
        self._container.mux(self._stream.encode())
        self._container.close()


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
