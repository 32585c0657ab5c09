"""mp4 files written frame by frame and atomically: trial videos, episode videos, LeRobot's video files."""
from __future__ import annotations

from fractions import Fraction

import numpy as np

from diffusion_framework.common.atomic import PendingFile


def _pyav_h264_available() -> bool:
    try:
        import av
    except ImportError:
        return False
    return "libx264" in av.codecs_available


class Mp4Writer:
    """RGB uint8 frames (H, W, 3) streamed into an mp4 as they come: H.264 with PyAV (frame i at time
    i / fps), else MPEG-4 part 2 with OpenCV unless `h264_only`. The file appears at `path` only when
    `close` finishes it (until then it is a `common.atomic.PendingFile` beside it); `abort` leaves nothing.
    `crf` (0 best .. 51), `pix_fmt` (yuv420p: what browsers play, odd sizes padded by one pixel; yuv444p:
    full colour resolution) and `keyframe_every` (frames; None: the encoder's choice) tune the H.264 stream."""

    def __init__(self, path: str, fps: float, crf: int = 20, pix_fmt: str = "yuv420p",
                 keyframe_every: int | None = None, h264_only: bool = False):
        self.path, self.fps = path, float(fps)
        self._pending: PendingFile | None = None  # the file being written, from the first frame on
        self.codec = "h264" if _pyav_h264_available() else "mp4v"
        if h264_only and self.codec != "h264":
            raise OSError(f"Mp4Writer({self.path}): needs H.264, and this PyAV has no libx264 encoder")
        self.options = {"crf": str(crf), "preset": "veryfast",
                        **({"g": str(keyframe_every)} if keyframe_every else {})}
        self.pix_fmt = pix_fmt
        self._out = None  # opened on the first frame, whose size it takes
        self.n_frames = 0

    def _open(self, tmp: str, h: int, w: int):
        """The encoder writing to `tmp`, for frames of h x w pixels."""
        if self.codec == "h264":
            import av

            container = av.open(tmp, "w")
            rate = Fraction(self.fps).limit_denominator(1001)
            stream = container.add_stream("libx264", rate=rate)
            pad = self.pix_fmt == "yuv420p"  # its chroma planes need even sides
            stream.width, stream.height, stream.pix_fmt = w + pad * (w % 2), h + pad * (h % 2), self.pix_fmt
            stream.time_base, stream.options = 1 / rate, self.options
            return container, stream
        import cv2

        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
        if not writer.isOpened():
            raise OSError(f"Mp4Writer({self.path}): OpenCV could not open an mp4v writer")
        return writer, None

    def append(self, rgb: np.ndarray) -> None:
        h, w = rgb.shape[:2]
        if self._out is None:
            pending = PendingFile(self.path)
            try:
                self._out = self._open(pending.tmp, h, w)
            except BaseException:
                pending.discard()
                raise
            self._pending = pending
        out, stream = self._out
        if stream is None:
            import cv2

            out.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        else:
            import av

            if stream.width != w or stream.height != h:
                rgb = np.pad(rgb, ((0, stream.height - h), (0, stream.width - w), (0, 0)), mode="edge")
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.n_frames
            out.mux(stream.encode(frame))
        self.n_frames += 1

    def _release(self) -> None:
        out, stream = self._out
        if stream is None:
            out.release()
        else:
            out.mux(stream.encode(None))
            out.close()

    def close(self) -> str:
        """Finish the file; returns the codec used."""
        if self._out is None:
            raise ValueError(f"Mp4Writer({self.path}): no frames to write")
        self._release()
        self._pending.commit()
        return self.codec

    def abort(self) -> None:
        if self._out is not None:
            self._release()
        if self._pending is not None:
            self._pending.discard()
