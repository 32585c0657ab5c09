"""The Meta Quest controller stream of the oculus_reader app (rail-berkeley/oculus_reader).

Its APK logs one line per frame under the logcat tag `wE9ryARX`: the controllers' 4x4 transforms
(row-major, 16 numbers) and the buttons, `<transforms>&<buttons>`:

    r:<16 numbers>|l:<16 numbers>&R,A,RTr,RJ,rightJS 0.1 -0.2,rightTrig 0.8,rightGrip 0.0,L,...

A transform is `r:` or `l:` (a hand missing from a frame is not tracked); the buttons are the
hand markers `R`/`L`, the pressed flags (A B RThU RJ RG RTr, X Y LThU LJ LG LTr) and the analog
values (`name v [v]`). We read `adb logcat -v epoch`, so each line starts with its unix time:

    1700000000.123  1234  1250 I wE9ryARX: r:1 0 0 0 ...&R,rightTrig 0.0,...

A capture (`python -m diffusion_framework.env.teleop.quest capture OUT.txt`) is that stream as
received; a replay delivers its lines at their recorded times. `QuestReader` reads either on a
background thread, keeping the newest sample and the buttons pressed since the last `take()`.
"""
from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from diffusion_framework.common.optional import require

TAG = "wE9ryARX"
APK_PACKAGE = "com.rail.oculus.teleop"
APK_ACTIVITY = f"{APK_PACKAGE}/{APK_PACKAGE}.MainActivity"
LOGCAT_COMMAND = f"logcat -v epoch {TAG}:I *:S"
LINE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s+\d+\s+\d+\s+[VDIWEFA]\s+" + TAG + r"\s*: (.*)$")
APK_HINT = ("install the oculus_reader APK: adb install teleop-debug.apk "
            "(oculus_reader/APK/ in github.com/rail-berkeley/oculus_reader)")


class MalformedLine(ValueError):
    """A line under the app's tag that does not parse."""


@dataclass(frozen=True)
class QuestSample:
    time: float  # unix time the headset logged it
    poses: dict[str, np.ndarray]  # "r"/"l" -> (4, 4) controller transform, headset frame
    pressed: frozenset[str]  # button flags held in this frame
    analog: dict[str, tuple[float, ...]]  # "rightTrig" -> (v,), "rightJS" -> (x, y), ...


def _numbers(text: str, count: int | None = None) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError as e:
        raise MalformedLine(str(e)) from None
    if (count is not None and len(values) != count) or not all(math.isfinite(v) for v in values):
        raise MalformedLine(f"expected {count or 'finite'} numbers, got {text!r}")
    return values


def parse_message(t: float, message: str) -> QuestSample:
    """One logged frame (the text after the tag) -> QuestSample; raises MalformedLine."""
    transforms, sep, buttons = message.partition("&")
    if not sep or "&" in buttons:
        raise MalformedLine("expected <transforms>&<buttons>")
    poses = {}
    for part in filter(None, transforms.split("|")):
        hand, colon, values = part.partition(":")
        if not colon or hand not in ("r", "l"):
            raise MalformedLine(f"bad transform {part[:20]!r}")
        poses[hand] = np.array(_numbers(values, 16)).reshape(4, 4)
    pressed, analog = set(), {}
    for token in filter(None, buttons.split(",")):
        name, _, values = token.partition(" ")
        if values:
            analog[name] = _numbers(values)
        else:
            pressed.add(name)
    return QuestSample(t, poses, frozenset(pressed - {"R", "L"}), analog)


def parse_line(line: str) -> QuestSample | None:
    """A `logcat -v epoch` line -> QuestSample; None for other apps' lines; raises MalformedLine."""
    if TAG not in line:
        return None
    match = LINE.match(line.rstrip("\r\n"))
    if not match:
        raise MalformedLine(f"not a `logcat -v epoch` line: {line[:60]!r}")
    return parse_message(float(match.group(1)), match.group(2))


def parse_samples(lines, skipped=lambda: None) -> Iterator[QuestSample]:
    """The samples among `lines`; other apps' lines are ignored, `skipped()` is called for a malformed one."""
    for line in lines:
        try:
            sample = parse_line(line)
        except MalformedLine:
            skipped()
            continue
        if sample is not None:
            yield sample


def replay_lines(path: str, stop: threading.Event) -> Iterator[str]:
    """The lines of a capture, each delivered at its recorded time after the first (wall clock)."""
    with open(path, errors="replace") as f:
        t0 = wall0 = None
        for line in f:
            match = LINE.match(line)
            if match:
                t = float(match.group(1))
                if t0 is None:
                    t0, wall0 = t, time.monotonic()
                if stop.wait(max(0.0, wall0 + (t - t0) - time.monotonic())):
                    return
            yield line


def open_replay(path: str) -> str:
    """Check a capture file exists before its replay starts."""
    try:
        with open(path):
            return path
    except OSError as e:
        raise RuntimeError(f"teleop=quest: cannot read the replay file {path!r} ({e.strerror}); "
                           "teleop.source is `adb` or a capture made with `python -m "
                           "diffusion_framework.env.teleop.quest capture OUT.txt`") from None


def _adb_device(adbutils, serial: str | None, address: str | None):
    client = adbutils.AdbClient()
    if address:
        client.connect(address, timeout=5.0)
        serial = address
    states = {info.serial: info.state for info in client.list()}
    if not states:
        raise RuntimeError("teleop=quest: no adb device; connect the Quest by USB (or teleop.address=IP:5555 "
                           "over Wi-Fi) and check `adb devices`")
    if serial is None and len(states) > 1:
        raise RuntimeError(f"teleop=quest: several adb devices {sorted(states)}; set teleop.serial")
    serial = serial or next(iter(states))
    state = states.get(serial, "absent")
    if state == "unauthorized":
        raise RuntimeError(f"teleop=quest: the Quest {serial} is unauthorised; put the headset on and allow "
                           "USB debugging")
    if state != "device":
        raise RuntimeError(f"teleop=quest: adb device {serial} is {state} (have {states}); check `adb devices`")
    return client.device(serial)


def open_adb(serial: str | None, address: str | None):
    """The live logcat stream of the Quest (`serial`, the only device, or `address` ip:port over Wi-Fi),
    with the oculus_reader app started."""
    adbutils = require("adbutils", "quest", "teleop=quest source=adb")
    try:
        device = _adb_device(adbutils, serial, address)
        if APK_PACKAGE not in device.shell(f"pm list packages {APK_PACKAGE}"):
            raise RuntimeError(f"teleop=quest: the oculus_reader app is not on the Quest; {APK_HINT}")
        device.shell(f"am start -n {APK_ACTIVITY}")
        device.shell("logcat -c")  # from now on: no old frames
        conn = device.shell(LOGCAT_COMMAND, stream=True)
    except adbutils.AdbError as e:
        raise RuntimeError(f"teleop=quest: adb failed ({e}); check `adb devices`") from None
    conn.conn.settimeout(0.1)
    return conn


def adb_lines(conn, stop: threading.Event) -> Iterator[str]:
    """Lines of a streaming adb shell connection until it closes or `stop` is set."""
    import adbutils  # noqa: PLC0415

    buffer = b""
    try:
        while not stop.is_set():
            try:
                chunk = conn.recv(4096)
            except adbutils.AdbTimeout:
                continue
            if not chunk:
                return
            *lines, buffer = (buffer + chunk).split(b"\n")
            yield from (line.decode(errors="replace") for line in lines)
    finally:
        conn.close()


class QuestReader:
    """Reads `lines` on a background thread: the newest sample (and when it arrived), the buttons pressed
    (rising edges) since the last `take()`, and a count of malformed lines, which are skipped."""

    def __init__(self, lines_of, what: str):
        self.lines_of, self.what = lines_of, what  # lines_of(stop) -> Iterator[str]
        self.malformed = 0
        self._lock, self._stop = threading.Lock(), threading.Event()
        self._sample, self._arrived, self._seq, self._taken = None, 0.0, 0, 0
        self._presses: set[str] = set()
        self._ended: str | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="quest-reader", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _publish(self, sample: QuestSample) -> None:
        with self._lock:
            held = self._sample.pressed if self._sample else frozenset()
            self._presses |= sample.pressed - held
            self._sample, self._arrived, self._seq = sample, time.monotonic(), self._seq + 1

    def _skipped(self) -> None:
        self.malformed += 1

    def _run(self) -> None:
        reason = f"the {self.what} ended"
        try:
            for sample in parse_samples(self.lines_of(self._stop), self._skipped):
                self._publish(sample)
        except Exception as e:  # noqa: BLE001 - reported to the control loop by take()
            reason = f"the {self.what} failed: {type(e).__name__}: {e}"
        with self._lock:
            self._ended = reason

    def take(self) -> tuple[QuestSample | None, float, frozenset[str]]:
        """(newest sample or None, its age in s, buttons pressed since the last take); raises RuntimeError
        once the stream has ended and its last sample was taken."""
        with self._lock:
            if self._ended and self._seq == self._taken and not self._stop.is_set():
                raise RuntimeError(f"teleop=quest: {self._ended}; the arm was stopped")
            presses, self._presses, self._taken = frozenset(self._presses), set(), self._seq
            return self._sample, time.monotonic() - self._arrived, presses
