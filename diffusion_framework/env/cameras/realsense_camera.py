"""Intel RealSense colour stream through pyrealsense2 (optional extra: `pip install -e '.[realsense]'`)."""
from __future__ import annotations

import logging
import threading

import numpy as np

from diffusion_framework.common.clock import Clock, WallClock
from diffusion_framework.common.image import crop_to_aspect_and_resize
from diffusion_framework.common.optional import require
from diffusion_framework.data.contract import GLOBAL_CAMERA, WRIST_CAMERA
from diffusion_framework.env.cameras.base import Camera, Frame
from diffusion_framework.env.cameras.opencv_camera import CameraError

log = logging.getLogger(__name__)


class RealSenseCamera(Camera):
    """Colour frames read on a background thread that keeps only the newest one; `read` never waits.

    Frames are stamped with the device's global timestamp (capture time on the host clock, i.e. the
    env's WallClock); a device without global time gets the receipt time `clock.now() - latency_s`.
    Frames are centre-cropped to the aspect of `resolution` (H, W) and resized.
    """

    def __init__(self, serial: str | None = None, resolution=(96, 96), stream_size=(480, 640), fps: int = 30,
                 latency_s: float = 0.0, clock: Clock | None = None, timeout_s: float = 2.0):
        self._rs = require("pyrealsense2", "realsense", "camera=realsense")
        self.serial = serial
        self.resolution = (int(resolution[0]), int(resolution[1]))
        self.stream_size = stream_size
        self.fps = fps
        self.latency_s = float(latency_s)
        self.clock = clock or WallClock()
        self.timeout_s = float(timeout_s)  # for the first frame, and between frames before the device counts as gone
        self._pipeline = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._latest: Frame | None = None
        self._error: str | None = None
        self._running = False
        self._warned_domain = False
        self._name = f"RealSenseCamera {serial}"

    def _choose_serial(self) -> str:
        rs = self._rs
        serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not serials:
            raise CameraError("RealSenseCamera: no RealSense device connected")
        if self.serial is None and len(serials) > 1:
            raise CameraError(
                f"RealSenseCamera: {len(serials)} RealSense devices connected ({', '.join(serials)}) and no serial "
                f"given; set env.cameras.serials.{GLOBAL_CAMERA} and env.cameras.serials.{WRIST_CAMERA} so the wrist "
                "and the global camera are never swapped")
        if self.serial is not None and self.serial not in serials:
            raise CameraError(f"RealSenseCamera: no device with serial {self.serial!r}; connected: {serials}")
        return serials[0] if self.serial is None else self.serial

    def start(self) -> None:
        rs = self._rs
        serial = self._choose_serial()
        self._name = f"RealSenseCamera {serial}"
        config = rs.config()
        config.enable_device(serial)
        h, w = self.stream_size
        config.enable_stream(rs.stream.color, w, h, rs.format.rgb8, self.fps)
        self._pipeline = rs.pipeline()
        profile = self._pipeline.start(config)
        option = rs.option.global_time_enabled
        for sensor in profile.get_device().query_sensors():
            if sensor.supports(option):
                sensor.set_option(option, 1)
        self._latest, self._error, self._ready = None, None, threading.Event()
        self._running = True
        self._thread = threading.Thread(target=self._grab_loop, daemon=True, name=f"realsense-{serial}")
        self._thread.start()
        if not self._ready.wait(self.timeout_s) or self._latest is None:
            error = self._error
            self.stop()
            raise CameraError(f"{self._name}: no frame within {self.timeout_s} s of start"
                              + (f"; {error}" if error else ""))

    def _grab_loop(self) -> None:
        timeout_ms = int(self.timeout_s * 1000)
        while self._running:
            try:
                frames = self._pipeline.wait_for_frames(timeout_ms)
            except RuntimeError as err:  # pyrealsense2 raises RuntimeError on timeout or disconnect
                with self._lock:
                    self._error = f"device gone ({err})"
                break
            color = frames.get_color_frame()
            if color:
                rgb = np.array(color.get_data())  # a copy: the driver reuses its buffer
                frame = Frame(self._stamp(color), crop_to_aspect_and_resize(rgb, self.resolution))
                with self._lock:
                    self._latest = frame
                self._ready.set()
        self._ready.set()

    def _stamp(self, color) -> float:
        """Global device time (ms on the host clock) in seconds, else receipt time minus latency."""
        if color.get_frame_timestamp_domain() == self._rs.timestamp_domain.global_time:
            return color.get_timestamp() / 1000.0
        if not self._warned_domain:
            self._warned_domain = True
            log.warning("%s: frames are not in global time (domain %s); stamping receipt time minus latency_s=%s",
                        self._name, color.get_frame_timestamp_domain(), self.latency_s)
        return self.clock.now() - self.latency_s

    def read(self) -> Frame:
        if self._pipeline is None:
            raise CameraError(f"{self._name}: read() before start()")
        with self._lock:
            frame, error = self._latest, self._error
        if error is not None:
            raise CameraError(f"{self._name}: {error}")
        return frame

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s + 1.0)
            self._thread = None
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None
