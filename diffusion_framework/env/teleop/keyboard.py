"""Terminal keyboard teleoperation; works over SSH (cbreak-mode stdin, non-blocking reads).

Keys (also printed by `KeyboardTeleop.help()`):
  w/s  +x/-x     a/d  +y/-y     r/f  +z/-z        jog the target by `step_m`
  q/e  +yaw/-yaw i/k  +pitch/-pitch  j/l +roll/-roll   by `step_rad`
  o    open gripper    c  close gripper    space  toggle the clutch (arm holds while engaged)
  n    start episode   v  save   x  discard   y  mark success   Q  quit
"""
from __future__ import annotations

import os
import select
import sys
from dataclasses import dataclass

import numpy as np

from diffusion_framework.common.rotation import matrix_to_rotvec, rotvec_to_matrix
from diffusion_framework.data.contract import ROTATION
from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop.base import Teleop, TeleopCommand, TeleopEvent

TRANSLATION_KEYS = {"w": (0, 1), "s": (0, -1), "a": (1, 1), "d": (1, -1), "r": (2, 1), "f": (2, -1)}
ROTATION_KEYS = {"j": (0, 1), "l": (0, -1), "i": (1, 1), "k": (1, -1), "q": (2, 1), "e": (2, -1)}
EVENT_KEYS = {"n": TeleopEvent.START, "v": TeleopEvent.SAVE, "x": TeleopEvent.DISCARD,
              "y": TeleopEvent.SUCCESS, "Q": TeleopEvent.QUIT}


@dataclass
class KeyboardState:
    target: np.ndarray | None = None  # the pose being jogged; None until the first read
    closure: float = 0.0  # gripper 0 open .. 1 closed
    clutch: bool = False


def keys_to_command(keys: str, state: KeyboardState, robot_state: RobotState, pwm: GripperPWM,
                    step_m: float = 0.01, step_rad: float = 0.05) -> TeleopCommand:
    """Apply the keys pressed since the last tick to `state` (mutated) and return the command.

    Jogs are world-frame for translation and rotation (R_target <- R_jog @ R_target). A pure
    function of its inputs, so tests exercise it without a terminal.
    """
    if state.target is None:
        state.target = np.asarray(robot_state.eef_pose, float).copy()
    events = set()
    for key in keys:
        if key in EVENT_KEYS:
            events.add(EVENT_KEYS[key])
        elif key == " ":
            state.clutch = not state.clutch
            if not state.clutch:  # resume from where the arm actually is
                state.target = np.asarray(robot_state.eef_pose, float).copy()
        elif key == "o":
            state.closure = 0.0
        elif key == "c":
            state.closure = 1.0
        elif state.clutch:
            continue  # jogs are ignored while the clutch is engaged
        elif key in TRANSLATION_KEYS:
            axis, sign = TRANSLATION_KEYS[key]
            state.target[axis] += sign * step_m
        elif key in ROTATION_KEYS:
            axis, sign = ROTATION_KEYS[key]
            jog = np.zeros(3)
            jog[axis] = sign * step_rad
            state.target[ROTATION] = matrix_to_rotvec(rotvec_to_matrix(jog) @ rotvec_to_matrix(state.target[ROTATION]))
    target = None if state.clutch else state.target.copy()
    return TeleopCommand(target, pwm.from_closure(state.closure), frozenset(events))


class KeyboardTeleop(Teleop):
    def __init__(self, pwm: GripperPWM, control_period: float, *, step_m: float, step_rad: float,
                 discard_failed: bool, realtime: bool, stream=None):
        self.pwm = pwm
        self.control_period = control_period
        self.step_m = step_m
        self.step_rad = step_rad
        self.discard_failed, self.realtime = bool(discard_failed), bool(realtime)
        self.stream = stream or sys.stdin
        self.state = KeyboardState()
        self._saved_tty = None

    def help(self) -> str:
        return __doc__.split("Keys", 1)[1]

    def start(self) -> None:
        import termios  # noqa: PLC0415 - POSIX only
        import tty  # noqa: PLC0415

        if not self.stream.isatty():
            raise RuntimeError("KeyboardTeleop needs an interactive terminal on stdin (ssh -t, not a pipe)")
        fd = self.stream.fileno()
        self._saved_tty = termios.tcgetattr(fd)
        tty.setcbreak(fd)

    def reset(self, seed: int | None = None) -> None:
        self.state = KeyboardState()

    def _pending_keys(self) -> str:
        fd = self.stream.fileno()
        chunks = []
        while select.select([fd], [], [], 0.0)[0]:
            data = os.read(fd, 64)
            if not data:
                break
            chunks.append(data.decode(errors="ignore"))
        return "".join(chunks)

    def read(self, robot_state: RobotState) -> TeleopCommand:
        return keys_to_command(self._pending_keys(), self.state, robot_state, self.pwm, self.step_m, self.step_rad)

    def stop(self) -> None:
        if self._saved_tty is not None:
            import termios  # noqa: PLC0415

            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved_tty)
            self._saved_tty = None


@dataclass
class KeyboardTeleopConfig:
    """teleop=keyboard: jog by `step_m` metres and `step_rad` radians per key press; the person saves or
    discards each episode (`discard_failed: false`); simulated time runs at wall speed (`realtime`)."""

    _target_: str = "diffusion_framework.env.teleop.keyboard.KeyboardTeleop"
    step_m: float = 0.01
    step_rad: float = 0.05
    discard_failed: bool = False
    realtime: bool = True
