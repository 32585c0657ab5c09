"""Fakes of real devices at their libraries' boundaries: a SpaceMouse's HID device under pyspacemouse
(easyhid's Enumeration and HIDDevice) and a UR arm's RTDE interfaces (ur-rtde's classes)."""
from __future__ import annotations

import datetime
import struct
import threading
import time
from collections import deque

import numpy as np
from easyhid import HIDException

from diffusion_framework.env.homing import pose_between

HID_FULL = 350  # pyspacemouse's axis_scale: a raw value of 350 is full deflection


class FakeSpaceMouseHID:
    """A SpaceMouse Compact as easyhid shows it to pyspacemouse: HID reports in the device's own raw
    frame (x right, y toward you, z down; channel 1 translation, 2 rotation, 3 buttons). While the puck
    is deflected it repeats its reports every `period_s`, as the device does."""

    vendor_id, product_id = 0x256F, 0xC635
    path = "/dev/hidraw-fake"
    product_string, manufacturer_string, release_number, serial_number = "SpaceMouse Compact", "3Dconnexion", 1, "X"

    def __init__(self, period_s: float = 0.008):
        self.period_s = period_s
        self.reports: deque[bytearray] = deque()
        self.deflection = np.zeros(6)
        self.buttons = 0
        self.failures = 0  # the next reads that fail
        self.unplugged = False
        self.opened = threading.Event()
        self.closed = False
        self._last_repeat = 0.0
        self._lock = threading.Lock()

    # the HIDDevice API pyspacemouse calls
    def open(self) -> None:
        self.opened.set()

    def set_nonblocking(self, enable: bool) -> None:
        assert enable, "the teleop must read without blocking"

    def close(self) -> None:
        self.closed = True

    def read(self, size: int = 64, timeout=None) -> bytearray:
        with self._lock:
            if self.unplugged or self.failures:
                self.failures = max(0, self.failures - 1)
                raise HIDException("Failed to read from HID device: -1")
            now = time.monotonic()
            if not self.reports and self.deflection.any() and now - self._last_repeat >= self.period_s:
                self._queue_axes()
            if not self.reports:
                return bytearray([])
            self._last_repeat = now
            return self.reports.popleft().ljust(size, b"\0")

    # what the test does with the puck
    def deflect(self, x=0.0, y=0.0, z=0.0, roll=0.0, pitch=0.0, yaw=0.0) -> None:
        """Push the puck, in fractions of full deflection in the right-handed z-up frame (x right, y away
        from you, z up; turns about those axes); converted to the HID frame's raw values."""
        with self._lock:
            self.deflection = np.array([x, -y, -z, roll, -pitch, -yaw], float)
            self._queue_axes()

    def press(self, button: int, down: bool = True) -> None:
        with self._lock:
            self.buttons = self.buttons | (1 << button) if down else self.buttons & ~(1 << button)
            self.reports.append(bytearray([3, self.buttons]))

    def tap(self, button: int, hold_s: float = 0.05) -> None:
        self.press(button)
        time.sleep(hold_s)
        self.press(button, down=False)

    def _queue_axes(self) -> None:
        raw = np.round(self.deflection * HID_FULL).astype(int)
        self.reports.append(bytearray([1]) + struct.pack("<3h", *raw[:3]))
        self.reports.append(bytearray([2]) + struct.pack("<3h", *raw[3:]))


def fake_hid_enumeration(device: FakeSpaceMouseHID):
    """An easyhid.Enumeration stand-in that finds `device` (monkeypatched into pyspacemouse.api)."""

    class Enumeration:
        def __init__(self, vid=0, pid=0):
            self.device_list = [device]

        def find(self, **filters):
            return [device]

    return Enumeration


class FakeURArm:
    """The arm behind ur-rtde's interfaces: each servoL moves the TCP linearly to its pose over the call's
    `time`; servoStop holds it where it is. Records every servoL pose and when it came (time.time())."""

    def __init__(self, pose=(0.3, 0.0, 0.3, 3.14159, 0.0, 0.0), reachable: bool = True):
        self._from, self._to, self._t0, self._t1 = np.asarray(pose, float), np.asarray(pose, float), 0.0, 0.0
        self.reachable = reachable
        self.fail_servo = False
        self.servo_poses: list[np.ndarray] = []
        self.servo_times: list[float] = []
        self.servo_stops = 0
        self.analog_out: dict[int, float] = {}
        self.lock = threading.Lock()

    def pose(self) -> np.ndarray:
        with self.lock:
            now = time.monotonic()
            s = 1.0 if now >= self._t1 else (now - self._t0) / (self._t1 - self._t0)
            return pose_between(self._from, self._to, s)

    def servo(self, pose, dt: float) -> None:
        current = self.pose()
        with self.lock:
            self._from, self._to = current, np.asarray(pose, float)
            self._t0 = time.monotonic()
            self._t1 = self._t0 + dt
            self.servo_poses.append(self._to.copy())
            self.servo_times.append(time.time())

    def hold(self) -> None:
        current = self.pose()
        with self.lock:
            self._from = self._to = current
            self.servo_stops += 1


def fake_rtde(arm: FakeURArm):
    """Stand-ins for rtde_control.RTDEControlInterface, rtde_receive.RTDEReceiveInterface and
    rtde_io.RTDEIOInterface over `arm` (monkeypatch them into those modules)."""

    def connect(host):
        if not arm.reachable:
            raise RuntimeError(f"Failed to connect to the robot at {host}")  # what ur-rtde raises

    class Control:
        def __init__(self, host, frequency=-1.0, *args, **kw):
            connect(host)
            self.period_s = 1.0 / frequency if frequency > 0 else 0.002  # e-series: 500 Hz

        def servoL(self, pose, speed, acceleration, t, lookahead_time, gain) -> bool:  # noqa: N802
            assert np.all(np.isfinite(pose)) and len(pose) == 6, pose
            if arm.fail_servo:
                raise RuntimeError("RTDE control script is not running")
            arm.servo(pose, t)
            return True

        def servoStop(self, a=10.0) -> bool:  # noqa: N802
            arm.hold()
            return True

        def initPeriod(self):  # noqa: N802
            return datetime.timedelta(seconds=time.monotonic())

        def waitPeriod(self, t_start) -> None:  # noqa: N802
            time.sleep(max(0.0, t_start.total_seconds() + self.period_s - time.monotonic()))

        def stopScript(self) -> None:  # noqa: N802
            pass

        def disconnect(self) -> None:
            pass

    class Receive:
        def __init__(self, host, *args, **kw):
            connect(host)

        def getActualTCPPose(self) -> list:  # noqa: N802
            return arm.pose().tolist()

        def isConnected(self) -> bool:  # noqa: N802
            return arm.reachable

        def disconnect(self) -> None:
            pass

    class IO:
        def __init__(self, host, *args, **kw):
            connect(host)

        def setAnalogOutputVoltage(self, output_id: int, ratio: float) -> bool:  # noqa: N802
            arm.analog_out[output_id] = ratio
            return True

        def disconnect(self) -> None:
            pass

    return Control, Receive, IO
