"""robot=ur: a Universal Robots arm over ur-rtde (RTDE control + receive, optional analog-out gripper).

`command(target, pwm, at_time)` starts a straight-line segment from the pose being streamed now to
`target`, ending at `at_time` (wall clock, like the env's). A thread of the adapter's own streams the
segment's pose to `servoL` every servo period (`servo_hz`: 500 on e-series, 125 on CB3), the time
argument one period, so the arm's interpolator follows; after `at_time` it keeps streaming the
target (the arm holds there). servoL's `lookahead_s` smooths and delays the motion by about itself:
env.latency.robot_action_s (python -m diffusion_framework.env.calibrate) absorbs that delay.

Gripper: `gripper_analog_out` (0 or 1) drives a standard analog output's voltage with the closure
(0 open .. 1 closed) for a gripper or servo driver on that input; null: no gripper. The arm has no
gripper feedback here, so the state reports the last commanded PWM. Another gripper: subclass and
override `_grip(closure)`.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from omegaconf import MISSING

from diffusion_framework.common.optional import require
from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState, finite_command
from diffusion_framework.env.robots.segment import Segment

log = logging.getLogger(__name__)


class URRobot(Robot):
    """The UR adapter (the module docstring has its timing and gripper). Any error on the servo thread
    stops the arm and is raised by the next call."""

    def __init__(self, *, host: str, servo_hz: float, lookahead_s: float, gain: float, stop_decel_m_s2: float,
                 gripper_analog_out: int | None, gripper_pwm: GripperPWM):
        if not (servo_hz > 0 and 0.03 <= lookahead_s <= 0.2 and 100 <= gain <= 2000):
            raise ValueError(f"robot=ur: need servo_hz > 0, lookahead_s in [0.03, 0.2], gain in [100, 2000]; got "
                             f"{servo_hz}, {lookahead_s}, {gain}")
        self.host, self.servo_period = str(host), 1.0 / servo_hz
        self.servo_hz, self.lookahead_s, self.gain, self.stop_decel = float(servo_hz), lookahead_s, gain, stop_decel_m_s2
        self.gripper_analog_out, self.pwm = gripper_analog_out, gripper_pwm
        self._control = self._receive = self._io = None
        self._lock = threading.RLock()  # one caller of the control interface at a time
        self._segment: Segment | None = None  # None: not streaming (after connect or stop)
        self._gripper = self.pwm.open_us
        self._error: BaseException | None = None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None

    def connect(self) -> None:
        if self._control is not None:
            return
        rtde_control = require("rtde_control", "ur", "robot=ur")
        rtde_io = require("rtde_io", "ur", "robot=ur")
        rtde_receive = require("rtde_receive", "ur", "robot=ur")
        try:
            self._receive = rtde_receive.RTDEReceiveInterface(self.host)
            self._control = rtde_control.RTDEControlInterface(self.host, self.servo_hz)
            if self.gripper_analog_out is not None:
                self._io = rtde_io.RTDEIOInterface(self.host)
        except Exception as err:  # noqa: BLE001 - ur-rtde raises RuntimeError (and others) on a bad link
            self._control = self._receive = self._io = None
            raise ConnectionError(f"robot=ur: no RTDE connection to the arm at {self.host} ({err}); check the IP, "
                                  f"the cable and that the arm is on, in remote control mode") from None
        self._closing.clear()
        self._thread = threading.Thread(target=self._stream, daemon=True, name="ur-servo")
        self._thread.start()

    def _stream(self) -> None:
        """servoL the current segment's pose every servo period until close(); an error stops the arm."""
        try:
            while not self._closing.is_set():
                t_start = self._control.initPeriod()
                with self._lock:
                    if self._segment is not None:
                        pose = self._segment.sample(time.time())[0]
                        if not self._control.servoL(pose.tolist(), 0.0, 0.0, self.servo_period, self.lookahead_s,
                                                    self.gain):
                            raise RuntimeError("servoL refused (protective stop, or the RTDE script stopped?)")
                self._control.waitPeriod(t_start)
        except Exception as err:  # noqa: BLE001 - handed to the env's next call
            self._error = RuntimeError(f"robot=ur at {self.host}: {err}")
            self.stop()

    def _check(self) -> None:
        if self._control is None:
            raise RuntimeError(f"robot=ur at {self.host}: not connected (connect() first)")
        if self._error is not None:
            raise self._error

    def get_state(self) -> RobotState:
        self._check()
        if not self._receive.isConnected():
            raise ConnectionError(f"robot=ur: lost the RTDE connection to the arm at {self.host}")
        pose = np.asarray(self._receive.getActualTCPPose(), np.float64)
        return RobotState(time.time(), pose, self._gripper)

    def command(self, target_pose: np.ndarray, gripper_pwm: float, at_time: float) -> None:
        try:
            self._check()
            pose, pwm = finite_command(target_pose, gripper_pwm)
            now = time.time()
            with self._lock:
                current = self._segment or Segment.hold(self.get_state().eef_pose, now)
                self._segment = current.retarget(pose, now, float(at_time))
            self._grip_pwm(float(np.clip(pwm, self.pwm.low, self.pwm.high)))
        except Exception:
            self.stop()
            raise

    def _grip_pwm(self, pwm: float) -> None:
        if pwm != self._gripper:
            self._grip(self.pwm.to_closure(pwm))
            self._gripper = pwm

    def _grip(self, closure: float) -> None:
        """Drive the gripper to `closure` (0 open .. 1 closed)."""
        if self._io is not None and not self._io.setAnalogOutputVoltage(self.gripper_analog_out, closure):
            raise RuntimeError(f"robot=ur at {self.host}: analog output {self.gripper_analog_out} refused {closure}")

    def stop(self) -> None:
        """Stop streaming and decelerate (servoStop); the next command starts from where the arm is."""
        with self._lock:
            self._segment = None
            if self._control is not None:
                try:
                    self._control.servoStop(self.stop_decel)
                except Exception as err:  # noqa: BLE001 - stop runs on error paths: it must not mask them
                    log.error("robot=ur at %s: servoStop failed: %r", self.host, err)

    def close(self) -> None:
        if self._control is None:
            return
        self._closing.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.stop()
        with self._lock:
            try:
                self._control.stopScript()
                for interface in (self._control, self._receive, self._io):
                    if interface is not None:
                        interface.disconnect()
            except Exception as err:  # noqa: BLE001 - a dead link is closed already
                log.warning("robot=ur at %s: disconnecting failed: %r", self.host, err)
            self._control = self._receive = self._io = None


@dataclass
class URArmConfig:
    """robot=ur: `host` the arm's IP; `servo_hz` its servo rate (500 e-series, 125 CB3); servoL's
    `lookahead_s` (0.03-0.2) and `gain` (100-2000); `stop_decel_m_s2` servoStop's deceleration;
    `gripper_analog_out` the analog output driving the gripper (null: none); `gripper_pwm` its range."""

    _target_: str = "diffusion_framework.env.robots.ur.URRobot"
    host: str = MISSING
    servo_hz: float = 500.0
    lookahead_s: float = 0.1
    gain: float = 300.0
    stop_decel_m_s2: float = 10.0
    gripper_analog_out: Optional[int] = None
    gripper_pwm: GripperPWM = field(default_factory=GripperPWM)
