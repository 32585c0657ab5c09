"""Intel RealSense colour stream through pyrealsense2 (optional extra: `pip install .[realsense]`)."""
from __future__ import annotations

import cv2
import numpy as np

from diffusion_framework.common.clock import Clock, WallClock
from diffusion_framework.env.cameras.base import Camera, Frame
from diffusion_framework.env.cameras.opencv_camera import CameraError


class RealSenseUnavailableError(ImportError):
    pass


def _import_pyrealsense2():
    try:
        import pyrealsense2 as rs  # noqa: PLC0415 - optional dependency
    except ImportError as err:
        raise RealSenseUnavailableError(
            "RealSenseCamera needs the optional package pyrealsense2; install it with "
            "`pip install 'diffusion_framework[realsense]'` or use camera=opencv") from err
    return rs


class RealSenseCamera(Camera):
    def __init__(self, serial: str | None = None, resolution=(96, 96), stream_size=(480, 640), fps: int = 30,
                 latency_s: float = 0.0, clock: Clock | None = None):
        self._rs = _import_pyrealsense2()
        self.serial = serial
        self.resolution = (int(resolution[0]), int(resolution[1]))
        self.stream_size = stream_size
        self.fps = fps
        self.latency_s = latency_s
        self.clock = clock or WallClock()
        self._pipeline = None

    def start(self) -> None:
        rs = self._rs
        serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not serials:
            raise CameraError("RealSenseCamera: no RealSense device connected")
        if self.serial is not None and self.serial not in serials:
            raise CameraError(f"RealSenseCamera: no device with serial {self.serial!r}; connected: {serials}")
        config = rs.config()
        if self.serial is not None:
            config.enable_device(self.serial)
        h, w = self.stream_size
        config.enable_stream(rs.stream.color, w, h, rs.format.rgb8, self.fps)
        self._pipeline = rs.pipeline()
        self._pipeline.start(config)

    def read(self) -> Frame:
        if self._pipeline is None:
            raise CameraError("RealSenseCamera: read() before start()")
        frames = self._pipeline.wait_for_frames()
        rgb = np.asanyarray(frames.get_color_frame().get_data())
        h, w = self.resolution
        if rgb.shape[:2] != (h, w):
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        return Frame(self.clock.now() - self.latency_s, np.ascontiguousarray(rgb))

    def stop(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None
