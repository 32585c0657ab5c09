"""3Dconnexion SpaceMouse teleoperation (pyspacemouse on hidapi): the puck's 6-DoF deflection is a
velocity, integrated every control period into an absolute pose target that starts at the robot's
pose (at start and after every reset or clutch release).

Controls (a 2-button SpaceMouse Compact or Wireless; button numbers as pyspacemouse counts them):
  puck       move / turn the target; full deflection = max_speed_m_s / max_speed_rad_s, the dead-band ignored
  button 0   gripper: each press toggles open/closed (gripper_mode: toggle) or closed while held (hold)
  button 1   press: start an episode, press again: save it; hold it long_press_s: discard it
  clutch     clutch_button (off on a 2-button device, where letting go of the puck holds the arm): while
             held the arm holds; on release the target restarts from where the arm is
  Ctrl-C     stop collecting (the episode in flight is discarded)
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from diffusion_framework.common.optional import MissingExtraError, install_command, require
from diffusion_framework.common.rotation import matrix_to_rotvec, rotvec_to_matrix
from diffusion_framework.data.contract import POSITION, ROTATION
from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop.base import Teleop, TeleopCommand, TeleopEvent

log = logging.getLogger(__name__)

AXES = ("x", "y", "z", "roll", "pitch", "yaw")  # pyspacemouse's state fields, right-handed z-up frame


@dataclass(frozen=True)
class ButtonEdge:
    button: int
    pressed: bool
    t: float  # time.monotonic() when the report arrived


def open_spacemouse(device: str | None):
    """pyspacemouse's device (non-blocking reads, right-handed z-up axes), or one clear line why not."""
    try:
        pyspacemouse = require("pyspacemouse", "spacemouse", "teleop=spacemouse")
    except OSError as err:  # easyhid found no hidapi library to load
        raise MissingExtraError(f"teleop=spacemouse needs the hidapi library ({err}): "
                                f"{install_command('spacemouse')}") from None
    try:
        return pyspacemouse.open(device=device, nonblocking=True, axis_convention=pyspacemouse.AxisConvention.HID_Z_UP)
    except Exception as err:  # noqa: BLE001 - pyspacemouse raises RuntimeError/ValueError/OSError
        raise RuntimeError(f"teleop=spacemouse: cannot open the SpaceMouse ({err}); is it plugged in, and may "
                           f"this user read /dev/hidraw* (udev rule)?") from None


class SpaceMouseReader:
    """Reads the device on a thread of its own as fast as reports come, keeping the newest axes and
    every button edge. pyspacemouse's read() handles at most one HID report per call and, opened
    non-blocking, returns at once when none is pending: one read per control tick would fall ever
    further behind the device's queue (translation and rotation come in separate reports). A failed
    read is retried; reads failing for `disconnect_s` end the thread with an error `snapshot` raises."""

    def __init__(self, device, disconnect_s: float, idle_s: float = 0.001):
        self.device, self.disconnect_s, self.idle_s = device, float(disconnect_s), idle_s
        self._lock = threading.Lock()
        self._axes, self._updated = np.zeros(6), float("-inf")
        self._edges: list[ButtonEdge] = []
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="spacemouse-reader")
        self._thread.start()

    def _loop(self) -> None:
        seen_t, buttons, failing_since = -1.0, [], None  # -1: SpaceMouseState.t before any report
        while not self._stop.is_set():
            try:
                state = self.device.read()
            except Exception as err:  # noqa: BLE001 - hidapi errors surface as several types
                failing_since = failing_since or time.monotonic()
                if time.monotonic() - failing_since >= self.disconnect_s:
                    self._error = RuntimeError(f"SpaceMouse: reads failed for {self.disconnect_s} s ({err!r}): "
                                               f"was it unplugged?")
                    return
                log.debug("SpaceMouse read failed (%r), retrying", err)
                self._stop.wait(self.idle_s)
                continue
            failing_since = None
            if state.t == seen_t:  # no report pending
                self._stop.wait(self.idle_s)
                continue
            seen_t, now = state.t, time.monotonic()
            edges = [ButtonEdge(i, bool(b), now) for i, b in enumerate(state.buttons)
                     if bool(b) != (i < len(buttons) and bool(buttons[i]))]
            buttons = list(state.buttons)
            with self._lock:
                self._axes, self._updated = np.array([getattr(state, a) for a in AXES], float), now
                self._edges.extend(edges)

    def snapshot(self) -> tuple[np.ndarray, float, list[ButtonEdge]]:
        """The newest axes, their age (s), and the button edges since the last snapshot."""
        if self._error is not None:
            raise self._error
        with self._lock:
            edges, self._edges = self._edges, []
            return self._axes.copy(), time.monotonic() - self._updated, edges

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.device.close()


def dead_band(values: np.ndarray, band: float) -> np.ndarray:
    """Deflections in [-1, 1] with |v| <= band zeroed and the rest rescaled to start from 0 at the band."""
    v = np.clip(np.asarray(values, float), -1.0, 1.0)
    return np.sign(v) * np.clip((np.abs(v) - band) / (1.0 - band), 0.0, None)


def device_to_base(axes: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(6,) device velocities (translation, rotation) in the robot base frame; `rotation` is an
    orthogonal (3, 3) map (a reflection flips the sense of the turns, as pseudovectors do)."""
    return np.concatenate([rotation @ axes[POSITION], np.linalg.det(rotation) * rotation @ axes[ROTATION]])


def integrate(target: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
    """`target` moved by base-frame `velocity` (m/s, rad/s) for `dt` seconds (turns about base axes)."""
    rot = rotvec_to_matrix(velocity[ROTATION] * dt) @ rotvec_to_matrix(target[ROTATION])
    return np.concatenate([target[POSITION] + velocity[POSITION] * dt, matrix_to_rotvec(rot)])


class SpaceMouseTeleop(Teleop):
    """The SpaceMouse as a teleop (the module docstring lists its controls). Axes older than `stale_s`
    (a lagging or silent device) count as zero deflection: the target stays and the arm holds."""

    def __init__(self, pwm: GripperPWM, control_period: float, *, device: str | None, max_speed_m_s: float,
                 max_speed_rad_s: float, dead_band: float, axes_to_base: list, gripper_button: int,
                 gripper_mode: str, episode_button: int, clutch_button: int | None, long_press_s: float,
                 stale_s: float, disconnect_s: float, discard_failed: bool, realtime: bool):
        self.rotation = np.asarray(axes_to_base, float)
        if self.rotation.shape != (3, 3) or not np.allclose(self.rotation @ self.rotation.T, np.eye(3), atol=1e-6):
            raise ValueError(f"teleop.axes_to_base must be an orthogonal 3x3 matrix (a rotation or signed "
                             f"permutation), got {axes_to_base}")
        if gripper_mode not in ("toggle", "hold"):
            raise ValueError(f"teleop.gripper_mode must be 'toggle' or 'hold', got {gripper_mode!r}")
        if not 0 <= dead_band < 1:
            raise ValueError(f"teleop.dead_band must be in [0, 1), got {dead_band}")
        self.pwm, self.control_period, self.device = pwm, float(control_period), device
        self.max_speed = np.array([max_speed_m_s] * 3 + [max_speed_rad_s] * 3, float)
        self.dead_band, self.gripper_mode = float(dead_band), gripper_mode
        self.buttons = {"gripper": gripper_button, "episode": episode_button, "clutch": clutch_button}
        self.long_press_s, self.stale_s, self.disconnect_s = float(long_press_s), float(stale_s), float(disconnect_s)
        self.discard_failed, self.realtime = bool(discard_failed), bool(realtime)
        self._reader: SpaceMouseReader | None = None
        self.reset()

    def help(self) -> str:
        return __doc__.split("Controls", 1)[1]

    def start(self) -> None:
        if self._reader is None:
            self._reader = SpaceMouseReader(open_spacemouse(self.device), self.disconnect_s)

    def reset(self, seed: int | None = None) -> None:
        self.target: np.ndarray | None = None  # set from the robot's pose at the next read
        self.closed, self.clutch, self.in_episode = False, False, False
        self._episode_pressed_at: float | None = None

    def _on_edge(self, edge: ButtonEdge, events: set) -> None:
        if edge.button == self.buttons["gripper"]:
            if self.gripper_mode == "hold":
                self.closed = edge.pressed
            elif edge.pressed:
                self.closed = not self.closed
        elif edge.button == self.buttons["clutch"]:
            self.clutch = edge.pressed
            if not edge.pressed:
                self.target = None  # resume from where the arm actually is
        elif edge.button == self.buttons["episode"]:
            if edge.pressed:
                self._episode_pressed_at = edge.t
            elif self._episode_pressed_at is not None:  # a short press (a long one already discarded)
                events.add(TeleopEvent.SAVE if self.in_episode else TeleopEvent.START)
                self.in_episode, self._episode_pressed_at = not self.in_episode, None

    def _events(self, edges: list[ButtonEdge]) -> frozenset:
        events: set = set()
        for edge in edges:
            self._on_edge(edge, events)
        if self._episode_pressed_at is not None and time.monotonic() - self._episode_pressed_at >= self.long_press_s:
            events.add(TeleopEvent.DISCARD)
            self.in_episode, self._episode_pressed_at = False, None
        return frozenset(events)

    def read(self, robot_state: RobotState) -> TeleopCommand:
        if self._reader is None:
            raise RuntimeError("SpaceMouseTeleop.read before start()")
        axes, age, edges = self._reader.snapshot()
        events = self._events(edges)
        pwm = self.pwm.from_closure(1.0 if self.closed else 0.0)
        if self.clutch:
            return TeleopCommand(None, pwm, events)
        if self.target is None:
            self.target = np.asarray(robot_state.eef_pose, float).copy()
        if age <= self.stale_s:
            velocity = device_to_base(dead_band(axes, self.dead_band) * self.max_speed, self.rotation)
            self.target = integrate(self.target, velocity, self.control_period)
        return TeleopCommand(self.target.copy(), pwm, events)

    def stop(self) -> None:
        if self._reader is not None:
            self._reader, reader = None, self._reader
            reader.close()


@dataclass
class SpaceMouseTeleopConfig:
    """teleop=spacemouse. `device`: pyspacemouse's device name (null: the first one found). Full deflection
    moves the target at `max_speed_m_s` / `max_speed_rad_s`; deflections under `dead_band` (of full) are
    ignored. `axes_to_base`: the orthogonal matrix taking the device's x (right), y (away from you), z (up)
    to the robot base frame (identity: the device's away-from-you is the base's +y). Buttons:
    the module docstring (`gripper_mode`: toggle | hold; `clutch_button`: null = none). Axes older than
    `stale_s` hold the arm; reads failing for `disconnect_s` stop collection with an error."""

    _target_: str = "diffusion_framework.env.teleop.spacemouse.SpaceMouseTeleop"
    device: Optional[str] = None
    max_speed_m_s: float = 0.15
    max_speed_rad_s: float = 0.6
    dead_band: float = 0.1
    axes_to_base: List[List[float]] = field(default_factory=lambda: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    gripper_button: int = 0
    gripper_mode: str = "toggle"
    episode_button: int = 1
    clutch_button: Optional[int] = None
    long_press_s: float = 1.0
    stale_s: float = 0.2
    disconnect_s: float = 1.0
    discard_failed: bool = False
    realtime: bool = True
