"""Cameras: OpenCV on a real generated video file, the RealSense optional import, the sim camera."""
import sys

import cv2
import numpy as np
import pytest

from diffusion_framework.env.cameras.opencv_camera import CameraError, OpenCVCamera
from diffusion_framework.env.cameras.realsense_camera import RealSenseCamera, RealSenseUnavailableError
from diffusion_framework.env.cameras.sim_camera import SimCamera
from diffusion_framework.sim.world import make_world
from helpers_env import ManualTime


@pytest.fixture(scope="module")
def video_file(tmp_path_factory):
    """10 frames 120x160, frame k has a bright square at column 10k (BGR red)."""
    path = str(tmp_path_factory.mktemp("video") / "clip.avi")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    assert writer.isOpened()
    for k in range(10):
        img = np.zeros((120, 160, 3), np.uint8)
        img[40:80, 10 * k:10 * k + 40] = (0, 0, 255)
        writer.write(img)
    writer.release()
    return path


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
    with pytest.raises(RealSenseUnavailableError, match=r"pip install 'diffusion_framework\[realsense\]'"):
        RealSenseCamera()


def test_sim_camera_frames_carry_simulated_time():
    world = make_world("pick_place", render=True, image_size=(32, 40))
    try:
        world.reset(0, seed=0)
        cam = SimCamera(world.sim, "camera_1")
        world.sim.step_until(0.5)
        frame = cam.read()
        assert frame.rgb.shape == (32, 40, 3) and frame.timestamp == pytest.approx(0.5, abs=0.004)
    finally:
        world.close()
    with pytest.raises(ValueError, match="state-only"):
        SimCamera(make_world("pick_place", render=False).sim, "camera_0")


def test_sim_camera_latency_delivers_older_frames_with_their_capture_time():
    world = make_world("pick_place", render=True, image_size=(32, 40))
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
