"""Cameras: OpenCV on a real generated video file, RealSense through a fake pyrealsense2, the sim camera."""
import logging
import sys
import threading
import time
import types
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from diffusion_framework.common.image import crop_to_aspect_and_resize
from diffusion_framework.env.cameras.opencv_camera import CameraError, OpenCVCamera
from diffusion_framework.common.optional import MissingExtraError
from diffusion_framework.env.cameras.realsense_camera import RealSenseCamera
from diffusion_framework.env.cameras.sim_camera import SimCamera
from helpers_env import ManualTime, sim_world


def _write_mjpg(path: str, frames) -> str:
    """An MJPG .avi of 120x160 BGR frames at 10 fps, written by OpenCV itself."""
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def _square_at(k: int) -> np.ndarray:
    img = np.zeros((120, 160, 3), np.uint8)
    img[40:80, 10 * k:10 * k + 40] = (0, 0, 255)
    return img


@pytest.fixture(scope="module")
def video_file(tmp_path_factory):
    """10 frames 120x160, frame k has a bright square at column 10k (BGR red)."""
    return _write_mjpg(str(tmp_path_factory.mktemp("video") / "clip.avi"), [_square_at(k) for k in range(10)])


def test_opencv_camera_reads_resizes_converts_and_stamps(video_file):
    t = ManualTime(5.0)
    cam = OpenCVCamera(video_file, resolution=(48, 64), latency_s=0.03, clock=t)
    cam.start()
    try:
        frames = []
        for k in range(10):
            t.t = 5.0 + 0.1 * k
            frames.append(cam.read())
        assert all(f.rgb.shape == (48, 64, 3) and f.rgb.dtype == np.uint8 for f in frames)
        np.testing.assert_allclose([f.timestamp for f in frames], 5.0 + 0.1 * np.arange(10) - 0.03)
        red = frames[0].rgb[24, 8]
        assert red[0] > 150 and red[2] < 80  # BGR on disk -> RGB in memory
        columns = [np.argmax(f.rgb[24, :, 0] > 128) for f in frames]
        assert all(b > a for a, b in zip(columns, columns[1:]))  # the square moves right
        with pytest.raises(CameraError, match="end of video file"):
            cam.read()
    finally:
        cam.stop()


def test_opencv_camera_loops_a_file(video_file):
    cam = OpenCVCamera(video_file, resolution=(24, 32), clock=ManualTime(), loop=True)
    cam.start()
    try:
        first = cam.read().rgb
        for _ in range(9):
            cam.read()
        np.testing.assert_array_equal(cam.read().rgb, first)
    finally:
        cam.stop()


def test_opencv_camera_threaded_mode_keeps_the_newest_frame(video_file):
    cam = OpenCVCamera(video_file, resolution=(24, 32), loop=True, threaded=True)
    cam.start()
    try:
        a = cam.read()
        assert a.rgb.shape == (24, 32, 3)
    finally:
        cam.stop()


def test_opencv_camera_names_a_missing_source(tmp_path):
    with pytest.raises(CameraError, match="cannot open video file"):
        OpenCVCamera(str(tmp_path / "nope.mp4")).start()
    with pytest.raises(CameraError, match="before start"):
        OpenCVCamera(str(tmp_path / "nope.mp4")).read()


def test_realsense_without_the_package_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import now fails like a missing package
    with pytest.raises(MissingExtraError, match=r"^camera=realsense needs pyrealsense2: pip install -e '\.\[realsense\]'$"):
        RealSenseCamera()


def test_sim_camera_frames_carry_simulated_time():
    world = sim_world("pick_place", "task.image_size=[32,40]", render=True)
    try:
        world.reset(0, seed=0)
        cam = SimCamera(world.sim, "camera_1")
        world.sim.step_until(0.5)
        frame = cam.read()
        assert frame.rgb.shape == (32, 40, 3) and frame.timestamp == pytest.approx(0.5, abs=0.004)
    finally:
        world.close()
    with pytest.raises(ValueError, match="state-only"):
        SimCamera(sim_world("pick_place").sim, "camera_0")


def test_sim_camera_latency_delivers_older_frames_with_their_capture_time():
    world = sim_world("pick_place", "task.image_size=[32,40]", render=True)
    try:
        world.reset(0, seed=0)
        cam = SimCamera(world.sim, "camera_1", latency_s=0.2)
        stamps = []
        for k in range(6):
            world.sim.set_eef_target([0.02 * k, 0, 0.25], [0, 0, 0], world.sim.time + 0.1)
            world.sim.step_until(0.1 * k)
            stamps.append(cam.read().timestamp)
        np.testing.assert_allclose(stamps, [0.0, 0.0, 0.0, 0.1, 0.2, 0.3], atol=0.005)
        world.reset(0, seed=0)  # time jumps back to 0: the queue restarts
        assert cam.read().timestamp == 0.0
    finally:
        world.close()


# --- crop to the target aspect, never squash -------------------------------------------------

def _bordered_disc(h, w):
    """White, a black disc of radius h/3 at the centre, (w-h)/2 wide red (left) and blue (right) borders."""
    img = np.full((h, w, 3), 255, np.uint8)
    b = (w - h) // 2
    img[:, :b] = (255, 0, 0)
    img[:, w - b:] = (0, 0, 255)
    cv2.circle(img, (w // 2, h // 2), h // 3, (0, 0, 0), -1)
    return img


def _assert_centre_kept(rgb, size=96):
    """No border colour left, corners white, and the disc still round (diameter 2/3 of the frame both ways)."""
    assert rgb.shape == (size, size, 3)
    red_or_blue = np.abs(rgb[..., 0].astype(int) - rgb[..., 2].astype(int)) > 80
    assert not red_or_blue.any()
    assert rgb[0, 0].min() > 200 and rgb[-1, -1].min() > 200
    dark = rgb.max(axis=2) < 100
    width, height = int(dark[size // 2].sum()), int(dark[:, size // 2].sum())
    assert abs(width - height) <= 2 and abs(height - 2 * size / 3) <= 3


def test_crop_to_aspect_and_resize_crops_the_long_side():
    wide = _bordered_disc(480, 640)
    _assert_centre_kept(crop_to_aspect_and_resize(wide, (96, 96)))
    tall = np.ascontiguousarray(wide.transpose(1, 0, 2))  # borders now top and bottom
    _assert_centre_kept(crop_to_aspect_and_resize(tall, (96, 96)))
    same_aspect = crop_to_aspect_and_resize(wide, (48, 64))
    assert same_aspect.shape == (48, 64, 3) and same_aspect[24, 0, 0] > 200 and same_aspect[24, 0, 2] < 50


@pytest.fixture(scope="module")
def bordered_video(tmp_path_factory):
    """3 frames 120x160 of `_bordered_disc` (written as BGR: the borders swap colour, the check doesn't care)."""
    return _write_mjpg(str(tmp_path_factory.mktemp("video") / "bordered.avi"), [_bordered_disc(120, 160)] * 3)


def test_opencv_camera_crops_to_the_target_aspect(bordered_video):
    cam = OpenCVCamera(bordered_video, resolution=(96, 96), clock=ManualTime())
    cam.start()
    try:
        _assert_centre_kept(cam.read().rgb)
    finally:
        cam.stop()


# --- RealSense through a fake pyrealsense2 at its API boundary --------------------------------

class _FakeConfig:
    def __init__(self):
        self.device, self.streams = None, []

    def enable_device(self, serial):
        self.device = serial

    def enable_stream(self, *args):
        self.streams.append(args)


class _FakeSensor:
    def __init__(self, has_global_time):
        self.has_global_time, self.options = has_global_time, {}

    def supports(self, option):
        return self.has_global_time and option == "global_time_enabled"

    def set_option(self, option, value):
        if not self.supports(option):
            raise RuntimeError("option not supported by this sensor")
        self.options[option] = value


class _FakeColorFrame:
    def __init__(self, rgb, ts_ms, domain):
        self.rgb, self.ts_ms, self.domain = rgb, ts_ms, domain

    def get_data(self):
        return self.rgb

    def get_timestamp(self):
        return self.ts_ms

    def get_frame_timestamp_domain(self):
        return self.domain


class _FakePipeline:
    def __init__(self, rs):
        self.rs, self.config, self.stopped = rs, None, False

    def start(self, config):
        self.config = config
        device = SimpleNamespace(query_sensors=lambda: self.rs.sensors)
        return SimpleNamespace(get_device=lambda: device)

    def wait_for_frames(self, timeout_ms=5000):
        """One frame period; while `flowing` is clear, blocks like a stalled device (RuntimeError at timeout)."""
        rs = self.rs
        rs.callers.add(threading.current_thread())
        time.sleep(1 / 30)
        if not rs.flowing.is_set():
            rs.blocked.set()
            arrived = rs.flowing.wait(timeout_ms / 1000)
            rs.blocked.clear()
            if not arrived:
                raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        if rs.gone:
            raise RuntimeError("No device connected")
        ts_ms = 1.7e12 + 33.0 * len(rs.delivered_ms)
        rs.delivered_ms.append(ts_ms)
        return SimpleNamespace(get_color_frame=lambda: _FakeColorFrame(rs.image, ts_ms, rs.domain))

    def stop(self):
        self.stopped = True


class FakeRealSense(types.ModuleType):
    """The parts of pyrealsense2 RealSenseCamera uses, with a record of how it was used."""

    def __init__(self, serials, domain="global_time"):
        super().__init__("pyrealsense2")
        self.camera_info = SimpleNamespace(serial_number="serial_number")
        self.stream = SimpleNamespace(color="color")
        self.format = SimpleNamespace(rgb8="rgb8")
        self.option = SimpleNamespace(global_time_enabled="global_time_enabled")
        self.timestamp_domain = SimpleNamespace(global_time="global_time", system_time="system_time")
        self.serials, self.domain, self.image = list(serials), domain, _bordered_disc(480, 640)
        self.sensors = [_FakeSensor(False), _FakeSensor(True)]  # e.g. a motion sensor, the colour sensor
        self.flowing, self.blocked, self.gone = threading.Event(), threading.Event(), False
        self.flowing.set()
        self.delivered_ms, self.callers, self.pipelines = [], set(), []

    def context(self):
        devices = [SimpleNamespace(get_info=lambda key, s=s: {"serial_number": s}[key]) for s in self.serials]
        return SimpleNamespace(query_devices=lambda: devices)

    def config(self):
        return _FakeConfig()

    def pipeline(self):
        self.pipelines.append(_FakePipeline(self))
        return self.pipelines[-1]


@pytest.fixture
def fake_rs(monkeypatch):
    def install(serials=("111",), **kw):
        fake = FakeRealSense(serials, **kw)
        monkeypatch.setitem(sys.modules, "pyrealsense2", fake)
        return fake
    return install


def _eventually(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.01)


def test_realsense_read_returns_at_once_while_the_device_blocks(fake_rs):
    rs = fake_rs()
    cam = RealSenseCamera("111", timeout_s=5.0)
    cam.start()
    try:
        rs.flowing.clear()
        assert rs.blocked.wait(2.0)  # the camera thread now waits on a frame that is not coming
        held = cam.read().timestamp
        durations = []
        for _ in range(20):  # ~1 s of a stalled device
            t0 = time.perf_counter()
            frame = cam.read()
            durations.append(time.perf_counter() - t0)
            assert frame.timestamp == held
            time.sleep(0.05)
        assert rs.blocked.is_set() and max(durations) < 0.05
        assert threading.current_thread() not in rs.callers
        rs.flowing.set()
        _eventually(lambda: cam.read().timestamp > held)
    finally:
        cam.stop()


def test_realsense_stamps_frames_with_the_device_global_time(fake_rs):
    rs = fake_rs(serials=("111",))
    cam = RealSenseCamera(None, clock=ManualTime(5.0), latency_s=0.1)  # one device, no serial: use it
    cam.start()
    try:
        _eventually(lambda: len(rs.delivered_ms) >= 3)
        frame = cam.read()
        assert frame.timestamp in [ms / 1000 for ms in rs.delivered_ms]  # device ms -> s, not 5.0 - 0.1
        assert frame.timestamp == pytest.approx(1.7e9, abs=10.0)
        _assert_centre_kept(frame.rgb)
    finally:
        cam.stop()
    assert rs.pipelines[0].config.device == "111"
    assert rs.pipelines[0].config.streams == [("color", 640, 480, "rgb8", 30)]
    assert rs.sensors[1].options == {"global_time_enabled": 1} and rs.sensors[0].options == {}


def test_realsense_falls_back_to_receipt_time_without_global_time(fake_rs, caplog):
    rs = fake_rs(domain="system_time")
    caplog.set_level(logging.WARNING, logger="diffusion_framework.env.cameras.realsense_camera")
    cam = RealSenseCamera("111", clock=ManualTime(5.0), latency_s=0.1)
    cam.start()
    try:
        _eventually(lambda: len(rs.delivered_ms) >= 3)
        assert cam.read().timestamp == pytest.approx(4.9)
    finally:
        cam.stop()
    warnings = [r.getMessage() for r in caplog.records if "not in global time" in r.getMessage()]
    assert len(warnings) == 1 and "111" in warnings[0]


def test_realsense_never_guesses_which_device_is_which(fake_rs):
    rs = fake_rs(serials=("111", "222"))
    with pytest.raises(CameraError, match=r"111, 222.*env\.cameras\.serials\.camera_0.*camera_1"):
        RealSenseCamera(None).start()
    assert rs.pipelines == []
    with pytest.raises(CameraError, match=r"'999'.*'111', '222'"):
        RealSenseCamera("999").start()
    cam = RealSenseCamera("222")
    cam.start()
    cam.stop()
    assert rs.pipelines[0].config.device == "222"
    fake_rs(serials=())
    with pytest.raises(CameraError, match="no RealSense device connected"):
        RealSenseCamera("111").start()


def test_realsense_names_the_serial_when_no_frame_arrives_or_the_device_goes(fake_rs):
    rs = fake_rs()
    rs.flowing.clear()
    with pytest.raises(CameraError, match="RealSenseCamera 111: no frame within 0.3 s of start"):
        RealSenseCamera("111", timeout_s=0.3).start()
    assert rs.pipelines[0].stopped and not any(t.is_alive() for t in rs.callers)
    rs.flowing.set()
    cam = RealSenseCamera("111")
    cam.start()
    try:
        cam.read()
        rs.gone = True
        with pytest.raises(CameraError, match="RealSenseCamera 111: device gone"):
            _eventually(lambda: cam.read() is None)
    finally:
        cam.stop()


def test_realsense_stop_joins_the_thread(fake_rs):
    rs = fake_rs()
    cam = RealSenseCamera("111")
    cam.start()
    cam.stop()
    assert rs.callers and not any(t.is_alive() for t in rs.callers)
    assert rs.pipelines[0].stopped
    with pytest.raises(CameraError, match="before start"):
        cam.read()
