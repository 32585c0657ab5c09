"""teleop=quest: the oculus_reader logcat stream replayed from captures generated here (exact poses and
buttons), the live adb path with adbutils faked at its API, calibration, collect.py end to end."""
import logging
import os
import subprocess
import sys
import threading
import time
from datetime import datetime, timezone

import numpy as np
import pytest
from hydra.utils import instantiate

from diffusion_framework.common.optional import MissingExtraError
from diffusion_framework.common.paths import CONF_DIR, LAB_ENV
from diffusion_framework.common.rotation import matrix_to_rotvec, rotation_distance, rotvec_to_matrix
from diffusion_framework.configs import compose_config
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop import quest
from diffusion_framework.env.teleop.base import TeleopEvent
from diffusion_framework.env.teleop.quest import QuestTeleopConfig
from diffusion_framework.env.teleop.quest_stream import (MalformedLine, open_replay, parse_line, parse_samples,
                                                         replay_lines)
from helpers_quest import DT, T0, frames, line, message, transform, write

PWM = GripperPWM(1000, 2000)
ROBOT = np.array([0.1, -0.05, 0.2, 3.0, 0.1, 0.0])
R_HB = rotvec_to_matrix(np.array([0.3, -0.5, 1.2]))  # a non-trivial headset-to-base rotation


def teleop(source: str, **kw):
    """QuestTeleop as teleop=quest builds it, its config's defaults, `kw` changed."""
    return instantiate(QuestTeleopConfig(source=source, **kw), _partial_=True)(pwm=PWM, control_period=0.1)


def state(pose=ROBOT) -> RobotState:
    return RobotState(0.0, np.asarray(pose, float), 1234.0)


def read_at(tele, start: float, t: float, pose=ROBOT):
    """Read `tele` at `t` s into its replay (which began at `start`)."""
    time.sleep(max(0.0, start + t - time.monotonic()))
    return tele.read(state(pose))


def test_lines_parse_as_the_app_writes_them_and_malformed_ones_raise():
    pose, left = transform([0.1, 0.2, 0.3], [0, 0.2, 0]), transform([-0.1, 0, 0])
    sample = parse_line(line(0.5, message(pose, ("A", "RJ"), 0.7, left=left)))
    assert sample.time == pytest.approx(T0 + 0.5)
    np.testing.assert_allclose(sample.poses["r"], pose, atol=1e-6)
    np.testing.assert_allclose(sample.poses["l"], left, atol=1e-6)
    assert sample.pressed == {"A", "RJ"} and sample.analog["rightTrig"] == (0.7,)
    assert sample.analog["rightJS"] == (0.0, 0.0)
    assert parse_line("1700000000.000  1  2 I ActivityManager: r:1 2 3&R\n") is None
    good = line(0.0, message(pose))
    for bad in (good[:60], good.replace("0.300000 ", ""), good.replace("0.300000", "nan"),
                good.replace("&", ""), "garbage wE9ryARX: r:1&R\n"):
        with pytest.raises(MalformedLine):
            parse_line(bad)


def test_replay_keeps_the_captures_timing(tmp_path):
    path = write(tmp_path, frames(0.0, 0.52, transform([0, 0, 0])))  # 26 frames over 0.5 s
    start = time.monotonic()
    assert len([x for x in replay_lines(path, threading.Event()) if "wE9ryARX" in x]) == 26
    assert 0.45 <= time.monotonic() - start < 0.8


def plain_logcat_capture(fmt: str) -> list[str]:
    """0.3 s of frames (moving, A pressed midway, the trigger easing in) among other apps' lines, as
    `adb logcat` writes them with no tag filter: one line of another tag even names the app's tag."""
    out = [line(-0.5, "Start proc 4321:com.rail.oculus.teleop/u0a98 for top-activity", fmt, "ActivityManager")]
    for k, t in enumerate(np.arange(0.0, 0.3 - 1e-9, DT)):
        pose = transform([0.1 + 0.2 * t, 1.0, -0.4], [0.0, t, 0.0])
        out.append(line(t, message(pose, ("A",) if 5 <= k < 9 else (), trigger=t), fmt))
        if k % 4 == 0:
            out.append(line(t + 0.005, "FPS=72/72,Prd=34ms,Tear=0", fmt, "VrApi"))
            out.append(line(t + 0.007, "watching logcat for wE9ryARX frames", fmt, "Zygote"))
    return out


def test_a_plain_adb_logcat_capture_replays_as_its_epoch_twin(tmp_path):
    """`adb logcat > take.txt` (threadtime, every app's lines) replays the same samples at the same relative
    times as the same capture in `-v epoch`; other tags' lines are ignored, not counted as malformed."""
    replays = {}
    for fmt in ("epoch", "threadtime"):
        path, skipped = write(tmp_path, plain_logcat_capture(fmt), f"{fmt}.txt"), []
        start = time.monotonic()
        lines = replay_lines(open_replay(path), threading.Event())
        replays[fmt] = [(time.monotonic() - start, s) for s in parse_samples(lines, lambda: skipped.append(1))]
        assert not skipped
    (epoch, threadtime) = replays["epoch"], replays["threadtime"]
    assert len(epoch) == len(threadtime) == 15
    for (_, a), (_, b) in zip(epoch, threadtime):
        np.testing.assert_array_equal(a.poses["r"], b.poses["r"])
        assert a.pressed == b.pressed and a.analog == b.analog
    recorded = {fmt: np.array([s.time for _, s in r]) for fmt, r in replays.items()}
    np.testing.assert_allclose(np.diff(recorded["threadtime"]), np.diff(recorded["epoch"]), atol=1e-6)
    for fmt, replay in replays.items():
        arrived, due = np.array([w for w, _ in replay]), recorded[fmt] - recorded[fmt][0]
        assert np.all(arrived - arrived[0] >= due - 0.005) and arrived[-1] - arrived[0] < due[-1] + 0.15, fmt


@pytest.mark.parametrize("start", [datetime(2023, 12, 16, 23, 59, 59, 950000, timezone.utc),   # midnight
                                   datetime(2023, 12, 31, 23, 59, 59, 950000, timezone.utc),   # new year
                                   datetime(2023, 2, 28, 23, 59, 59, 950000, timezone.utc)])   # no Feb 29
def test_threadtime_time_goes_on_past_midnight(tmp_path, start):
    """Threadtime has no year and the parser uses the time of day: past midnight a day is counted on, so
    time stays monotonic (the month-day, Dec 31 -> Jan 1 or Feb 28 -> Mar 1, does not matter)."""
    lines = [line(t, message(transform([t, 1.0, 0.0])), "threadtime", start=start.timestamp())
             for t in np.arange(0.0, 0.2 - 1e-9, DT)]
    assert lines[0].startswith(start.strftime("%m-%d 23:59:59.950")) and " 00:00:00.010 " in lines[3]
    samples = list(parse_samples(lines))
    np.testing.assert_allclose(np.diff([s.time for s in samples]), DT, atol=1e-6)
    begun = time.monotonic()
    assert len(list(replay_lines(write(tmp_path, lines), threading.Event()))) == 11  # with the header line
    assert 0.17 <= time.monotonic() - begun < 0.5  # paced across midnight: neither a day's wait nor a rush


@pytest.mark.parametrize("body, problem", [
    ([f"I/wE9ryARX( 4321): {message(transform([0, 1.0, 0]))}\n"] * 3,  # `adb logcat -v brief`
     r"line 2 is not a logcat line in a format we read: 'I/wE9ryARX\( 4321\)"),
    (frames(0.0, 0.1, transform([0, 1.0, 0])) + frames(0.1, 0.2, transform([0, 1.0, 0]), "threadtime"),
     "line 7 is threadtime but line 2 is epoch"),
    ([line(0.0, "Displayed com.rail.oculus.teleop/.MainActivity", tag="ActivityManager")],
     "it has no line of the oculus_reader app .tag wE9ryARX."),
    ([line(0.0, "hello"), line(0.02, "world")],
     "none of its frames parses .the first, line 2: expected <transforms>&<buttons>"),
])
def test_a_capture_in_no_format_we_read_is_refused_by_name(tmp_path, body, problem):
    path = write(tmp_path, body, "take.txt")
    with pytest.raises(RuntimeError, match=f"the capture '.*take.txt' cannot be replayed: {problem}") as err:
        teleop(path).start()
    assert "1700000000.123  1234  1250 I wE9ryARX" in str(err.value)  # the formats read, by example
    assert "11-14 22:13:20.123  1234  1250 I wE9ryARX" in str(err.value)
    assert str(err.value).endswith("`adb logcat -v epoch -s wE9ryARX > take.txt`")


def test_replayed_motion_maps_onto_the_arm_through_the_clutch_buttons_and_trigger(tmp_path):
    """Segments of 0.2 s, each read in its middle: rest, a move (A: start), B held while the controller
    is carried away, released (no jump), a move from there (A: save), a jump (clipped)."""
    c0, d1, d2 = np.array([0.2, 1.0, -0.3]), np.array([0.02, -0.01, 0.015]), np.array([0.0, 0.02, 0.0])
    away = c0 + d1 + [0.3, 0.2, 0.0]
    segments = [(transform(c0), dict(trigger=0.0)),
                (transform(c0 + d1, [0, 0.1, 0]), dict(pressed=("A",), trigger=0.5)),
                (transform(away, [0, 0.1, 0]), dict(pressed=("B",), trigger=0.95)),
                (transform(away, [0, 0.1, 0]), dict(trigger=0.95)),
                (transform(away + d2, [0, 0.1, 0]), dict(pressed=("A",), trigger=0.95)),
                (transform(away + d2 + [0.5, 0, 0], [0, 0.1, 1.0]), dict(trigger=0.95))]
    lines = [x for k, (pose, kw) in enumerate(segments) for x in frames(0.2 * k, 0.2 * (k + 1), pose, **kw)]
    tele = teleop(write(tmp_path, lines), headset_to_base=R_HB.tolist(), translation_scale=0.5)
    tele.start()
    start = time.monotonic()
    try:
        cmds = [read_at(tele, start, 0.2 * k + 0.1) for k in range(3)]
        held = cmds[1].target_pose
        cmds += [read_at(tele, start, 0.2 * k + 0.1, held) for k in range(3, 6)]
    finally:
        tele.stop()
    np.testing.assert_allclose(cmds[0].target_pose, ROBOT, atol=1e-9)
    np.testing.assert_allclose(held[:3], ROBOT[:3] + 0.5 * R_HB @ d1, atol=1e-6)
    expected_rot = R_HB @ rotvec_to_matrix([0, 0.1, 0]) @ R_HB.T @ rotvec_to_matrix(ROBOT[3:])
    assert rotation_distance(held[3:], matrix_to_rotvec(expected_rot)) < 1e-5  # composed, in base axes
    assert [c.events for c in cmds] == [set(), {TeleopEvent.START}, set(), set(), {TeleopEvent.SAVE}, set()]
    assert [c.gripper_pwm for c in cmds[:3]] == [1000.0, pytest.approx(1500.0), 2000.0]
    assert cmds[2].target_pose is None  # clutch: the arm holds while the controller is carried away
    np.testing.assert_allclose(cmds[3].target_pose, held, atol=1e-9)  # re-anchored: no jump
    np.testing.assert_allclose(cmds[4].target_pose[:3], held[:3] + 0.5 * R_HB @ d2, atol=1e-6)
    step = cmds[5].target_pose - cmds[4].target_pose
    assert np.linalg.norm(step[:3]) == pytest.approx(0.03)  # clipped to max_step_m
    assert rotation_distance(cmds[5].target_pose[3:], cmds[4].target_pose[3:]) == pytest.approx(0.2)


def test_discard_malformed_lines_a_gap_and_the_end_of_the_stream(tmp_path, caplog):
    pose = transform([0.0, 1.0, 0.0])
    good = line(0.1, message(pose))
    bad = [good[:70] + "\n", good.replace("0.000000 ", "", 1), good.replace("1.000000", "nan", 1),
           line(0.1, "r:1 0 0&")]  # truncated, 15 numbers, NaN, a short transform
    lines = frames(0.0, 0.1, pose) + bad + frames(0.1, 0.2, pose, pressed=("RJ",)) + frames(0.6, 0.8, pose)
    tele = teleop(write(tmp_path, lines))
    tele.start()
    start = time.monotonic()
    caplog.set_level(logging.WARNING)
    try:
        first = read_at(tele, start, 0.15)
        gap = [read_at(tele, start, t) for t in (0.45, 0.5, 0.55)]
        back = read_at(tele, start, 0.7, pose=ROBOT + [0.01, 0, 0, 0, 0, 0])
        told = sum("no controller data" in r.message for r in caplog.records)
        with pytest.raises(RuntimeError, match="replay of .* ended"):
            for t in (1.0, 1.1):
                read_at(tele, start, t)
    finally:
        tele.stop()
    assert first.events == {TeleopEvent.DISCARD} and first.target_pose is not None
    assert all(c.target_pose is None for c in gap)
    assert told == 1  # told once
    np.testing.assert_allclose(back.target_pose, ROBOT + [0.01, 0, 0, 0, 0, 0], atol=1e-9)  # from where it is
    assert tele.reader.malformed == 4


def test_head_motion_while_clutched_does_not_jump_the_arm_but_while_following_it_moves_it(tmp_path):
    """The app logs the controller relative to the headset. Segments of 0.2 s: following; B held while
    the head turns 10 degrees (the controller still); B released: re-anchored there, no jump; the head
    turned back while following: the target moves ~9 cm (hand 0.5 m away) and 10 degrees."""
    hand = transform([0.0, 0.0, -0.5])  # in the room: 0.5 m in front of the head
    turned = np.linalg.inv(transform([0, 0, 0], [0, np.radians(10), 0])) @ hand  # as the app logs it
    segments = [(hand, ()), (turned, ("B",)), (turned, ()), (hand, ())]
    lines = [x for k, (pose, pressed) in enumerate(segments) for x in frames(0.2 * k, 0.2 * (k + 1), pose,
                                                                             pressed=pressed)]
    tele = teleop(write(tmp_path, lines), max_step_m=1.0, max_step_rad=1.0)  # unclipped: the whole move
    tele.start()
    start = time.monotonic()
    try:
        cmds = [read_at(tele, start, 0.2 * k + 0.1) for k in range(4)]
    finally:
        tele.stop()
    np.testing.assert_allclose(cmds[0].target_pose, ROBOT, atol=1e-9)
    assert cmds[1].target_pose is None
    np.testing.assert_allclose(cmds[2].target_pose, ROBOT, atol=1e-9)  # re-anchored at the release: no jump
    moved = cmds[3].target_pose - ROBOT
    assert np.linalg.norm(moved[:3]) == pytest.approx(2 * 0.5 * np.sin(np.radians(5)), abs=1e-5)  # 8.7 cm
    assert rotation_distance(cmds[3].target_pose[3:], ROBOT[3:]) == pytest.approx(np.radians(10), abs=1e-5)


def test_a_missing_replay_file_names_itself(tmp_path):
    with pytest.raises(RuntimeError, match="cannot read the replay file .*nope.txt"):
        teleop(str(tmp_path / "nope.txt")).start()


class FakeConnection:
    """adbutils' streaming shell connection: `recv` hands out the capture in odd-sized chunks, then EOF."""

    def __init__(self, data: bytes):
        self.chunks = [data[i:i + 333] for i in range(0, len(data), 333)]
        self.conn = self  # the socket, for settimeout
        self.closed = False

    def settimeout(self, t):
        pass

    def recv(self, n):
        time.sleep(0.02)
        return self.chunks.pop(0) if self.chunks else b""

    def close(self):
        self.closed = True


class FakeClient:
    """adbutils.AdbClient: `list()` of (serial, state), `connect`, `device(serial).shell(...)`."""

    devices: dict = {}
    data = b""
    commands: list = []

    def connect(self, addr, timeout=None):
        FakeClient.devices = {addr: "device"}

    def list(self):
        import types

        return [types.SimpleNamespace(serial=s, state=st) for s, st in FakeClient.devices.items()]

    def device(self, serial):
        return self

    def shell(self, cmd, stream=False):
        FakeClient.commands.append(cmd)
        if stream:
            return FakeConnection(FakeClient.data)
        return "package:com.rail.oculus.teleop" if cmd.startswith("pm list") and FakeClient.installed else ""

    def install(self, path_or_url, nolaunch=False, uninstall=False, silent=False, callback=None,
                flags=["-r", "-t"]):  # noqa: B006 - adbutils' signature
        """AdbDevice.install: push, then `pm install <flags>`, which a test-only (debug) APK needs -t for."""
        import adbutils

        FakeClient.commands.append(f"pm install {' '.join(flags)} {path_or_url}")
        if "-t" not in flags:
            raise adbutils.AdbInstallError("Failure [INSTALL_FAILED_TEST_ONLY: installPackageLI]")
        FakeClient.installed = True


@pytest.fixture
def fake_adb(monkeypatch):
    import adbutils

    monkeypatch.setattr(adbutils, "AdbClient", FakeClient)
    FakeClient.devices, FakeClient.commands, FakeClient.installed = {"1WMHH000X00000": "device"}, [], True
    return FakeClient


def test_live_adb_stream_drives_the_arm_and_its_end_raises(fake_adb):
    fake_adb.data = "".join(frames(0.0, 0.2, transform([0.0, 1.0, 0.0]), trigger=0.95)).encode()
    tele = teleop("adb", serial="1WMHH000X00000")
    tele.start()
    try:
        time.sleep(0.1)
        cmd = tele.read(state())
        np.testing.assert_allclose(cmd.target_pose, ROBOT, atol=1e-9)
        assert cmd.gripper_pwm == 2000.0
        with pytest.raises(RuntimeError, match="adb logcat stream ended"):
            for _ in range(100):
                time.sleep(0.02)
                tele.read(state())
    finally:
        tele.stop()
    assert any(c.startswith("am start -n com.rail.oculus.teleop/") for c in fake_adb.commands)
    assert any(c.startswith("logcat -v epoch wE9ryARX") for c in fake_adb.commands)


def test_wifi_address_is_connected(fake_adb):
    fake_adb.devices, fake_adb.data = {}, line(0.0, message(transform([0, 0, 0]))).encode()
    tele = teleop("adb", address="192.168.1.20:5555")
    tele.start()
    tele.stop()
    assert fake_adb.devices == {"192.168.1.20:5555": "device"}


@pytest.mark.parametrize("devices, kw, message_", [
    ({}, {}, "no adb device; connect the Quest by USB"),
    ({"1WMHH000X00000": "unauthorized"}, {}, "unauthorised; put the headset on and allow USB debugging"),
    ({"a": "device", "b": "device"}, {}, "several adb devices .*set teleop.serial"),
    ({"a": "device"}, {"serial": "b"}, "adb device b is absent"),
])
def test_live_adb_problems_name_what_to_check(fake_adb, devices, kw, message_):
    fake_adb.devices = devices
    with pytest.raises(RuntimeError, match=message_):
        teleop("adb", **kw).start()


def test_a_missing_apk_or_adbutils_says_what_to_install(fake_adb, monkeypatch):
    monkeypatch.setattr(FakeClient, "shell", lambda self, cmd, stream=False: "")
    with pytest.raises(RuntimeError, match=r"rail-berkeley/oculus_reader.*quest install teleop-debug.apk, or "
                                           r"adb install -r -t teleop-debug.apk$"):
        teleop("adb").start()
    monkeypatch.setitem(sys.modules, "adbutils", None)
    with pytest.raises(MissingExtraError, match=r"^teleop=quest source=adb needs adbutils: pip install -e '\.\[quest\]'$"):
        teleop("adb").start()


def test_install_puts_the_debug_apk_on_as_test_only_and_refuses_an_lfs_pointer(fake_adb, tmp_path, capsys):
    """`quest install APK` as upstream's install(test=True): `pm install -r -t`, which the debug APK needs."""
    fake_adb.installed = False
    apk = tmp_path / "teleop-debug.apk"
    apk.write_bytes(b"PK\x03\x04" + bytes(60))
    quest.main(["install", str(apk)])
    assert fake_adb.commands[0] == f"pm install -r -t {apk}" and fake_adb.installed
    assert "installed on the Quest" in capsys.readouterr().out
    apk.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:ea98\nsize 27000000\n")
    with pytest.raises(RuntimeError, match="is a Git LFS pointer, not the APK; `git lfs install && git lfs pull`"):
        quest.main(["install", str(apk)])
    with pytest.raises(RuntimeError, match="cannot read the APK .*nope.apk"):
        quest.main(["install", str(tmp_path / "nope.apk")])
    assert len(fake_adb.commands) == 2  # neither reached the headset


def test_bad_config_values_are_named():
    with pytest.raises(ValueError, match="teleop.headset_to_base"):
        teleop("adb", headset_to_base=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])
    with pytest.raises(ValueError, match="teleop.trigger_range"):
        teleop("adb", trigger_range=[0.9, 0.1])
    with pytest.raises(ValueError, match="teleop.hand"):
        teleop("adb", hand="middle")


def test_calibration_maps_the_push_onto_x_and_is_loaded_by_composing(tmp_path, monkeypatch):
    """Hold still 0.6 s, push 15 cm along the robot's +x (and a little up), press A: the stored rotation
    maps the push onto +x and the headset's up onto +z; conf/teleop/quest.yaml loads it for the rig."""
    yaw = rotvec_to_matrix([0, 0, 0.7])
    default = np.array(QuestTeleopConfig().headset_to_base)
    truth = yaw @ default  # the operator stands 0.7 rad off the robot's axis
    rest = np.array([0.1, 1.1, -0.4])
    push = truth.T @ [0.15, 0.0, 0.0] + [0.0, 0.02, 0.0]
    lines = frames(0.0, 0.6, transform(rest))
    lines += [line(0.6 + 0.4 * s, message(transform(rest + s * push))) for s in np.linspace(0, 1, 21)]
    lines += frames(1.02, 1.12, transform(rest + push), pressed=("A",))
    lab = tmp_path / "lab"
    monkeypatch.setenv(LAB_ENV, str(lab))
    quest.main(["calibrate", "lab1", "--source", write(tmp_path, lines)])
    assert (lab / "teleop" / "quest_calibration" / "lab1.yaml").is_file()
    assert not os.path.exists(os.path.join(CONF_DIR, "teleop", "quest_calibration"))  # the tracked conf/ stays
    cfg = compose_config("collect", ["operator=t", "teleop=quest", "teleop/quest_calibration=lab1"])
    loaded = np.array(cfg.teleop.headset_to_base, float)
    np.testing.assert_allclose(loaded, truth, atol=1e-5)
    levelled = push - push[1] * np.array([0, 1.0, 0])
    np.testing.assert_allclose(loaded @ levelled / np.linalg.norm(levelled), [1, 0, 0], atol=1e-5)
    np.testing.assert_allclose(loaded @ [0, 1.0, 0], [0, 0, 1], atol=1e-9)
    default_cfg = compose_config("collect", ["operator=t", "teleop=quest"])
    assert default_cfg.teleop.headset_to_base == QuestTeleopConfig().headset_to_base  # no default.yaml there


def test_calibration_refuses_a_moving_start_or_a_short_push(tmp_path):
    moving = [line(t, message(transform([t * 0.2, 1.0, 0.0]))) for t in np.arange(0, 0.6, DT)]
    with pytest.raises(RuntimeError, match="held still"):
        quest.calibrate_headset(parse_samples(moving + frames(0.6, 0.7, transform([0.3, 1, 0]), pressed=("A",))))
    still = frames(0.0, 0.6, transform([0.0, 1.0, 0.0])) + frames(0.6, 0.7, transform([0.01, 1, 0]), pressed=("A",))
    with pytest.raises(RuntimeError, match="at least 5 cm"):
        quest.calibrate_headset(parse_samples(still))


def test_collect_py_env_real_with_a_replayed_quest_saves_the_motion(tmp_path):
    """collect.py env=real (a Hydra-built fake arm on unix time, OpenCV cameras on a video file) with
    teleop=quest replaying a capture: rest, A (start), 5 cm along the robot's +x, A (save)."""
    import cv2

    from helpers_train import REPO_ROOT

    video = str(tmp_path / "scene.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    for k in range(120):
        writer.write(np.full((120, 160, 3), k % 256, np.uint8))
    writer.release()
    c0 = np.array([0.0, 1.0, 0.0])
    move = np.array(QuestTeleopConfig().headset_to_base).T @ [0.05, 0.0, 0.0]  # the robot's +x, headset frame
    lines = frames(0.0, 0.8, transform(c0)) + frames(0.8, 1.0, transform(c0), pressed=("A",))
    lines += [line(1.0 + s, message(transform(c0 + s * move))) for s in np.arange(0, 1.0, DT)]
    lines += frames(2.0, 2.5, transform(c0 + move)) + frames(2.5, 2.7, transform(c0 + move), pressed=("A",))
    lines += frames(2.7, 6.0, transform(c0 + move))
    data = tmp_path / "real.zarr"
    cmd = [sys.executable, "collect.py", "env=real", "env.robot._target_=helpers_env.WallFakeArm",
           "camera@env.cameras=opencv", f"env.cameras.sources.camera_0={video}",
           f"env.cameras.sources.camera_1={video}", "task.image_size=[32,32]", "teleop=quest",
           f"teleop.source={write(tmp_path, lines)}", "operator=alice", "n_episodes=1",
           f"dataset_path={data}", "progress=false", f"hydra.run.dir={tmp_path / 'hydra'}"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.join(REPO_ROOT, "tests"), REPO_ROOT])}
    proc = subprocess.run(cmd, cwd=REPO_ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          env=env, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with ReplayBuffer.open(data) as rb:
        assert rb.n_episodes == 1
        actions = rb.get_episode(0)["action"]
    assert 12 <= len(actions) <= 22  # start at 0.8 s, save at 2.5 s, 10 Hz
    np.testing.assert_allclose(actions[-1, :3] - actions[0, :3], [0.05, 0.0, 0.0], atol=1e-6)
    assert np.all(np.diff(actions[:, 0]) >= -1e-9) and np.ptp(actions[:, 3:6], axis=0).max() < 1e-6


def test_capture_writes_the_live_stream_as_a_replayable_file(fake_adb, tmp_path):
    fake_adb.data = "".join(frames(0.0, 0.3, transform([0.0, 1.0, 0.0]), pressed=("A",))).encode()
    out = str(tmp_path / "take1.txt")
    quest.main(["capture", out])
    with open(out) as f:
        assert [parse_line(x).pressed for x in f] == [{"A"}] * 15
    tele = teleop(out)
    tele.start()
    try:
        time.sleep(0.1)
        assert tele.read(state()).events == {TeleopEvent.START}
    finally:
        tele.stop()
    assert "clutch" in tele.help() and "joystick click" in tele.help()
