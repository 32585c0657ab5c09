"""The Meta Quest controller stream of the oculus_reader app (rail-berkeley/oculus_reader).

Its APK logs one line per frame under the logcat tag `wE9ryARX`: the controllers' 4x4 transforms
(row-major, 16 numbers) and the buttons, `<transforms>&<buttons>`:

    r:<16 numbers>|l:<16 numbers>&R,A,RTr,RJ,rightJS 0.1 -0.2,rightTrig 0.8,rightGrip 0.0,L,...

A transform is `r:` or `l:` (a hand missing from a frame is not tracked), the controller's pose
relative to the headset (the app logs `headPose.Inverted() * handPose`, so turning the head moves
it); the buttons are the hand markers `R`/`L`, the pressed flags (A B RThU RJ RG RTr, X Y LThU LJ LG
LTr) and the analog values (`name v [v]`). The live stream is `adb logcat -v epoch`, each line
starting with its unix time; a capture may also be plain `adb logcat > take.txt`, the default
threadtime format, each line starting with its month-day and time of day:

    1700000000.123  1234  1250 I wE9ryARX: r:1 0 0 0 ...&R,rightTrig 0.0,...
    11-14 22:13:20.123  1234  1250 I wE9ryARX: r:1 0 0 0 ...&R,rightTrig 0.0,...

Lines of other tags are ignored, as upstream's reader does. A capture (`python -m
diffusion_framework.env.teleop.quest capture OUT.txt`) is that stream as received; a replay delivers
its lines at their recorded times. `QuestReader` reads either on a background thread, keeping the
newest sample and the buttons pressed since the last `take()`.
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
APK_SOURCE = "oculus_reader/APK/teleop-debug.apk in github.com/rail-berkeley/oculus_reader (Git LFS)"
INSTALL_FLAGS = ["-r", "-t"]  # replace an older copy; -t: the debug APK may be test-only (upstream: test=True)
APK_HINT = (f"install the oculus_reader APK ({APK_SOURCE}): python -m diffusion_framework.env.teleop.quest "
            "install teleop-debug.apk, or adb install -r -t teleop-debug.apk")
LOGCAT_COMMAND = f"logcat -v epoch {TAG}:I *:S"
CAPTURE_COMMAND = (f"`python -m diffusion_framework.env.teleop.quest capture take.txt` or "
                   f"`adb logcat -v epoch -s {TAG} > take.txt`")
_ENTRY = r"\s+\d+\s+\d+\s+[VDIWEFA]\s+(?P<tag>.*?)\s*: (?P<message>.*)$"  # PID TID LEVEL TAG: message
FORMATS = {  # logcat's line formats we read: the stamp's pattern, an example for messages
    "epoch": (re.compile(r"^\s*(?P<epoch>\d+(?:\.\d+)?)" + _ENTRY),
              f"`logcat -v epoch`: 1700000000.123  1234  1250 I {TAG}: r:...&..."),
    "threadtime": (re.compile(r"^\d\d-\d\d\s+(?P<h>\d\d):(?P<m>\d\d):(?P<s>\d\d(?:\.\d+)?)" + _ENTRY),
                   f"the default threadtime: 11-14 22:13:20.123  1234  1250 I {TAG}: r:...&..."),
}
DAY = 86400.0


class MalformedLine(ValueError):
    """A line under the app's tag that does not parse."""


@dataclass(frozen=True)
class QuestSample:
    time: float  # when the headset logged it (s): unix time, or (threadtime) time of day counted on past midnight
    poses: dict[str, np.ndarray]  # "r"/"l" -> (4, 4) controller transform, relative to the headset
    pressed: frozenset[str]  # button flags held in this frame
    analog: dict[str, tuple[float, ...]]  # "rightTrig" -> (v,), "rightJS" -> (x, y), ...


@dataclass(frozen=True)
class LogcatLine:
    format: str  # a key of FORMATS
    stamp: float  # epoch: unix time; threadtime: seconds since midnight (the month-day is not used)
    tag: str
    message: str


def logcat_line(line: str) -> LogcatLine | None:
    """A logcat line in one of FORMATS, split; None for anything else."""
    text = line.rstrip("\r\n")
    for name, (pattern, _) in FORMATS.items():
        match = pattern.match(text)
        if match:
            g = match.groupdict()
            stamp = float(g["epoch"]) if name == "epoch" else int(g["h"]) * 3600 + int(g["m"]) * 60 + float(g["s"])
            return LogcatLine(name, stamp, g["tag"], g["message"])
    return None


class LogClock:
    """The times of a stream's logcat lines, in order. Epoch stamps are unix time; threadtime stamps are
    a time of day, so each is placed on the day that puts it within 12 h of the line before: past
    midnight (and so across a month's or a year's end) time goes on."""

    def __init__(self):
        self.last: float | None = None

    def time(self, line: LogcatLine) -> float:
        t = line.stamp
        if line.format == "threadtime" and self.last is not None:
            t += DAY * round((self.last - t) / DAY)
        self.last = t
        return t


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


def app_line(line: str) -> LogcatLine | None:
    """The app's logcat line, split; None for other tags' lines (as upstream's reader, which keeps the
    lines naming the tag); raises MalformedLine for a line naming the tag in no format of FORMATS."""
    if TAG not in line:
        return None
    entry = logcat_line(line)
    if entry is None:
        raise MalformedLine(f"not a logcat line in a format we read: {line[:60]!r}")
    return entry if entry.tag == TAG else None


def parse_line(line: str, clock: LogClock | None = None) -> QuestSample | None:
    """A logcat line -> QuestSample, timed by `clock` (one for all of a stream's lines); None for other
    tags' lines; raises MalformedLine."""
    entry = app_line(line)
    if entry is None:
        return None
    return parse_message((clock or LogClock()).time(entry), entry.message)


def parse_samples(lines, skipped=lambda: None) -> Iterator[QuestSample]:
    """The samples among `lines`; other apps' lines are ignored, `skipped()` is called for a malformed one."""
    clock = LogClock()
    for line in lines:
        try:
            sample = parse_line(line, clock)
        except MalformedLine:
            skipped()
            continue
        if sample is not None:
            yield sample


def replay_lines(path: str, stop: threading.Event) -> Iterator[str]:
    """The lines of a capture, each of the app's delivered at its recorded time after the first (wall clock)."""
    clock, t0, wall0 = LogClock(), None, None
    with open(path, errors="replace") as f:
        for line in f:
            try:
                entry = app_line(line)
            except MalformedLine:  # the parser skips it
                entry = None
            if entry is not None:
                t = clock.time(entry)
                if t0 is None:
                    t0, wall0 = t, time.monotonic()
                if stop.wait(max(0.0, wall0 + (t - t0) - time.monotonic())):
                    return
            yield line


def open_replay(path: str) -> str:
    """A capture's path, once it reads as one (`check_capture`); RuntimeError naming what is wrong."""
    try:
        with open(path, errors="replace") as f:
            check_capture(path, f)
    except OSError as e:
        raise RuntimeError(f"teleop=quest: cannot read the replay file {path!r} ({e.strerror}); "
                           f"teleop.source is `adb` or a capture made with {CAPTURE_COMMAND}") from None
    return path


def check_capture(path: str, lines) -> None:
    """The app's lines of a capture all in one format of FORMATS, and one of them a frame that parses
    (others are skipped when replayed); else RuntimeError naming the file, the line and what was expected."""
    first = None  # (number, format) of the app's first line
    parsed, problem = False, None  # whether a frame parsed; why the first one did not
    for number, line in enumerate(lines, 1):
        try:
            entry = app_line(line)
        except MalformedLine:
            raise _refused(path, f"line {number} is not a logcat line in a format we read: {line[:80]!r}") from None
        if entry is None:
            continue
        if first is None:
            first = (number, entry.format)
        elif entry.format != first[1]:
            raise _refused(path, f"line {number} is {entry.format} but line {first[0]} is {first[1]}; "
                                 "one format a file")
        if not parsed:
            error = _frame_problem(number, entry)
            parsed, problem = error is None, problem or error
    if first is None:
        raise _refused(path, f"it has no line of the oculus_reader app (tag {TAG}); was the app running?")
    if not parsed:
        raise _refused(path, f"none of its frames parses (the first, {problem})")


def _frame_problem(number: int, entry: LogcatLine) -> str | None:
    try:
        parse_message(0.0, entry.message)
    except MalformedLine as e:
        return f"line {number}: {e}"
    return None


def _refused(path: str, what: str) -> RuntimeError:
    formats = " or ".join(example for _, example in FORMATS.values())
    return RuntimeError(f"teleop=quest: the capture {path!r} cannot be replayed: {what}. Expected the app's "
                        f"logcat lines as {formats}; capture with {CAPTURE_COMMAND}")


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
        if not _has_app(device):
            raise RuntimeError(f"teleop=quest: the oculus_reader app is not on the Quest; {APK_HINT}")
        device.shell(f"am start -n {APK_ACTIVITY}")
        device.shell("logcat -c")  # from now on: no old frames
        conn = device.shell(LOGCAT_COMMAND, stream=True)
    except adbutils.AdbError as e:
        raise RuntimeError(f"teleop=quest: adb failed ({e}); check `adb devices`") from None
    conn.conn.settimeout(0.1)
    return conn


def _has_app(device) -> bool:
    return APK_PACKAGE in device.shell(f"pm list packages {APK_PACKAGE}")


def install_apk(path: str, serial: str | None, address: str | None) -> None:
    """Install the oculus_reader APK file `path` on the Quest (`serial`, the only device, or `address`)
    as upstream does (`pm install -r -t`: a debug build may be test-only); RuntimeError saying why not."""
    adbutils = require("adbutils", "quest", "installing the Quest's app")
    check_apk(path)
    try:
        device = _adb_device(adbutils, serial, address)
        device.install(path, nolaunch=True, silent=True, flags=INSTALL_FLAGS)
        installed = _has_app(device)
    except adbutils.AdbError as e:
        raise RuntimeError(f"teleop=quest: installing {path} on the Quest failed ({e}); check `adb devices`, "
                           f"or try adb install {' '.join(INSTALL_FLAGS)} {path}") from None
    if not installed:
        raise RuntimeError(f"teleop=quest: {path} installed, but {APK_PACKAGE} is not on the Quest: is it "
                           f"the oculus_reader APK ({APK_SOURCE})?")


def check_apk(path: str) -> None:
    """An APK is a zip file; a clone without Git LFS has a small text pointer in its place."""
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError as e:
        raise RuntimeError(f"teleop=quest: cannot read the APK {path!r} ({e.strerror}); take {APK_SOURCE}") from None
    if head.startswith(b"version https://git-lfs"):
        raise RuntimeError(f"teleop=quest: {path!r} is a Git LFS pointer, not the APK; `git lfs install && "
                           "git lfs pull` in the oculus_reader clone")
    if not head.startswith(b"PK"):
        raise RuntimeError(f"teleop=quest: {path!r} is not an APK (a zip file); take {APK_SOURCE}")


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
