"""Any camera OpenCV can open: a V4L2 device index (USB webcam) or a video file."""
from __future__ import annotations

import threading

import cv2

from diffusion_framework.common.clock import Clock, WallClock
from diffusion_framework.common.image import crop_to_aspect_and_resize
from diffusion_framework.env.cameras.base import Camera, Frame


class CameraError(RuntimeError):
    pass


class OpenCVCamera(Camera):
    """Frames centre-cropped to the aspect of `resolution` (H, W) and resized, RGB, stamped
    `clock.now() - latency_s` when received.

    A device is read on a background thread that keeps only the newest frame (no stale driver
    buffer); a video file is read one frame per `read` (deterministic, for tests and replays) and
    `loop=True` rewinds at its end.
    """

    def __init__(self, source: int | str, resolution=(96, 96), latency_s: float = 0.0,
                 clock: Clock | None = None, loop: bool = False, threaded: bool | None = None):
        self.source = source
        self.resolution = (int(resolution[0]), int(resolution[1]))
        self.latency_s = float(latency_s)
        self.clock = clock or WallClock()
        self.loop = loop
        self.threaded = isinstance(source, int) if threaded is None else threaded
        self._cap: cv2.VideoCapture | None = None
        self._latest: Frame | None = None
        self._lock = threading.Lock()
        self._running = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            kind = "device index" if isinstance(self.source, int) else "video file"
            raise CameraError(f"OpenCVCamera: cannot open {kind} {self.source!r}")
        self._cap = cap
        if self.threaded:
            self._running = True
            self._grab_one()
            self._thread = threading.Thread(target=self._grab_loop, daemon=True, name=f"camera-{self.source}")
            self._thread.start()

    def _decode(self) -> Frame | None:
        ok, bgr = self._cap.read()
        if not ok and self.loop and not isinstance(self.source, int):
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._cap.read()
        if not ok:
            return None
        rgb = cv2.cvtColor(crop_to_aspect_and_resize(bgr, self.resolution), cv2.COLOR_BGR2RGB)
        return Frame(self.clock.now() - self.latency_s, rgb)

    def _grab_one(self) -> None:
        frame = self._decode()
        if frame is not None:
            with self._lock:
                self._latest = frame
        else:
            self._running = False

    def _grab_loop(self) -> None:
        while self._running:
            self._grab_one()

    def read(self) -> Frame:
        if self._cap is None:
            raise CameraError(f"OpenCVCamera {self.source!r}: read() before start()")
        if self.threaded:
            with self._lock:
                frame = self._latest
        else:
            frame = self._decode()
        if frame is None:
            raise CameraError(f"OpenCVCamera {self.source!r}: no frame (device gone or end of video file)")
        return frame

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None
