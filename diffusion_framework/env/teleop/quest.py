"""Meta Quest teleoperation as the paper collects demonstrations (the oculus_reader app's stream).

Buttons (configurable; also printed by `QuestTeleop.help()`):
  move the controller   the arm follows it 1:1 (teleop.translation_scale), rotations composed
  B held                clutch: the arm holds while you reposition the controller (or look around);
                        released, it follows from there: no jump
  trigger               gripper (pressed in: closed)
  A                     start recording; pressed again: save
  joystick click        discard the episode
  keep the headset still: the controller is read relative to it, so turning your head 10 degrees
  moves the arm's target ~9 cm (hand 0.5 m away). Best: the headset on a fixed stand (its proximity
  sensor covered so it stays awake), facing as when calibrated; else hold B while you move your head.

    python -m diffusion_framework.env.teleop.quest capture OUT.txt [--serial S] [--address IP:PORT]
    python -m diffusion_framework.env.teleop.quest calibrate RIG [--source adb|FILE]
    python -m diffusion_framework.env.teleop.quest install teleop-debug.apk [--serial S] [--address IP:PORT]

`capture` records the live stream (Ctrl-C ends it) for `teleop.source=OUT.txt`; `calibrate` asks you
to hold the controller still, push it along the robot's +x and press A, and writes the headset-to-base
rotation to lab/teleop/quest_calibration/RIG.yaml (`teleop/quest_calibration=RIG` loads it; `default`
is loaded when it exists); `install` puts the oculus_reader APK on the headset (`pm install -r -t`).
"""
from __future__ import annotations

import argparse
import logging
import os
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from diffusion_framework.common.atomic import write_atomically
from diffusion_framework.common.paths import lab_dir
from diffusion_framework.common.rotation import matrix_to_rotvec
from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop.base import ClutchedPoseMapper, Teleop, TeleopCommand, TeleopEvent
from diffusion_framework.env.teleop.quest_stream import (QuestReader, QuestSample, adb_lines, install_apk, open_adb,
                                                         open_replay, parse_samples, replay_lines)

log = logging.getLogger(__name__)
HANDS = {"right": ("r", "rightTrig"), "left": ("l", "leftTrig")}
HEADSET_UP = np.array([0.0, 1.0, 0.0])  # the Quest's tracking frame: y up (x right, z towards the operator)
CALIBRATE_PROMPT = ("Put the headset where it stays while you teleoperate (on its stand, or on your head kept "
                    "still: the controller is read relative to it). Hold the controller still, then push it "
                    "10-20 cm along the robot's +x and press A")


def rotation_config(matrix, key: str) -> np.ndarray:
    """A 3x3 rotation from config, checked orthonormal and right-handed."""
    r = np.asarray(matrix, float)
    if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or np.linalg.det(r) < 0:
        raise ValueError(f"teleop.{key}: expected a 3x3 rotation matrix (rows orthonormal, det +1), got {matrix}")
    return r


def controller_pose(transform: np.ndarray) -> np.ndarray:
    """(4, 4) controller transform -> (6,) position + rotation vector (rotation re-orthonormalised)."""
    u, _, vt = np.linalg.svd(transform[:3, :3])
    return np.concatenate([transform[:3, 3], matrix_to_rotvec(u @ vt)])


def open_source(source: str, serial: str | None, address: str | None) -> QuestReader:
    """A reader of the live headset (`adb`) or of a capture's replay (a file path)."""
    if source == "adb":
        conn = open_adb(serial, address)
        return QuestReader(lambda stop: adb_lines(conn, stop), "adb logcat stream")
    path = open_replay(source)
    return QuestReader(lambda stop: replay_lines(path, stop), f"replay of {path}")


class QuestTeleop(Teleop):
    """The right (or left) Quest controller drives the arm through `ClutchedPoseMapper`; read once per
    tick from a background reader keeping the newest sample. No sample for `stale_s`: the arm holds
    and the operator is told once; the stream ending raises."""

    def __init__(self, pwm: GripperPWM, control_period: float, *, source: str, serial: str | None,
                 address: str | None, hand: str, headset_to_base, translation_scale: float,
                 max_step_m: float, max_step_rad: float, trigger_range, clutch_button: str,
                 record_button: str, discard_button: str, stale_s: float, discard_failed: bool, realtime: bool):
        if hand not in HANDS:
            raise ValueError(f"teleop.hand: expected one of {sorted(HANDS)}, got {hand!r}")
        lo, hi = (float(v) for v in trigger_range)
        if not 0 <= lo < hi <= 1:
            raise ValueError(f"teleop.trigger_range: expected [low, high] with 0 <= low < high <= 1, got {trigger_range}")
        self.pwm, self.control_period = pwm, control_period
        self.source, self.serial, self.address = str(source), serial, address
        (self.pose_key, self.trigger_key), self.trigger_range = HANDS[hand], (lo, hi)
        self.mapper_args = dict(translation_scale=float(translation_scale), max_step_m=float(max_step_m),
                                max_step_rad=float(max_step_rad),
                                device_to_base=rotation_config(headset_to_base, "headset_to_base"))
        self.buttons = {"clutch": clutch_button, "record": record_button, "discard": discard_button}
        self.stale_s = float(stale_s)
        self.discard_failed, self.realtime = bool(discard_failed), bool(realtime)
        self.reader: QuestReader | None = None
        self.reset()

    def help(self) -> str:
        return __doc__.split("Buttons", 1)[1].split("\n\n")[0]

    def start(self) -> None:
        self.reader = open_source(self.source, self.serial, self.address)
        self.reader.start()

    def stop(self) -> None:
        if self.reader is not None:
            self.reader.stop()
            if self.reader.malformed:
                log.warning("teleop=quest: skipped %d malformed lines", self.reader.malformed)

    def reset(self, seed: int | None = None) -> None:
        self.mapper = ClutchedPoseMapper(**self.mapper_args)
        self.recording, self._stale = False, False

    def _events(self, presses: frozenset[str]) -> frozenset[TeleopEvent]:
        if self.buttons["discard"] in presses:
            self.recording = False
            return frozenset({TeleopEvent.DISCARD})
        if self.buttons["record"] in presses:
            self.recording = not self.recording
            return frozenset({TeleopEvent.START if self.recording else TeleopEvent.SAVE})
        return frozenset()

    def _fresh(self, sample: QuestSample | None, age: float) -> bool:
        """Whether the newest sample is recent; tells the operator once when it is not, and when it is again."""
        fresh = sample is not None and age <= self.stale_s
        if fresh == self._stale:
            self._stale = not fresh
            if self._stale:
                log.warning("teleop=quest: no controller data for %.0f ms: the arm holds (headset asleep? app "
                            "closed? controller out of view?)", self.stale_s * 1e3)
            else:
                log.warning("teleop=quest: controller data again: the arm follows from where it is")
        return fresh

    def gripper(self, sample: QuestSample, robot_state: RobotState) -> float:
        """The trigger's travel across `trigger_range` -> PWM (the arm's gripper while there is none)."""
        value = sample.analog.get(self.trigger_key)
        if not value:
            return robot_state.gripper_pwm
        lo, hi = self.trigger_range
        return self.pwm.from_closure((value[0] - lo) / (hi - lo))

    def read(self, robot_state: RobotState) -> TeleopCommand:
        sample, age, presses = self.reader.take()
        events = self._events(presses)
        if not self._fresh(sample, age):
            self.mapper.update(None, True, robot_state.eef_pose)
            pwm = robot_state.gripper_pwm if sample is None else self.gripper(sample, robot_state)
            return TeleopCommand(None, pwm, events)
        transform = sample.poses.get(self.pose_key)
        clutch = transform is None or self.buttons["clutch"] in sample.pressed
        pose = None if transform is None else controller_pose(transform)
        target = self.mapper.update(pose, clutch, robot_state.eef_pose)
        return TeleopCommand(target, self.gripper(sample, robot_state), events)


def calibrate_headset(samples, hand: str = "right", button: str = "A", still_s: float = 0.5,
                      still_m: float = 0.01, min_push_m: float = 0.05) -> np.ndarray:
    """The headset-to-base rotation from a stream of samples: the controller held still for `still_s`
    (its rest position), pushed along the robot's +x, then `button` pressed. The push, levelled, is +x;
    the headset's up is +z."""
    key, rest, t0, held = HANDS[hand][0], [], None, frozenset()
    for sample in samples:
        if key not in sample.poses:
            continue
        pos = sample.poses[key][:3, 3]
        t0 = sample.time if t0 is None else t0
        if sample.time - t0 <= still_s:
            rest.append(pos)
        elif button in sample.pressed - held:
            return _push_rotation(np.array(rest), pos, still_m, min_push_m)
        held = sample.pressed
    raise RuntimeError(f"quest calibrate: the stream ended before {button} was pressed after the push")


def _push_rotation(rest: np.ndarray, end: np.ndarray, still_m: float, min_push_m: float) -> np.ndarray:
    start = np.median(rest, axis=0)
    if np.max(np.linalg.norm(rest - start, axis=1)) > still_m:
        raise RuntimeError(f"quest calibrate: the controller moved more than {still_m * 100:.0f} cm while it "
                           "should be held still; start again")
    push = end - start
    x = push - (push @ HEADSET_UP) * HEADSET_UP
    if np.linalg.norm(x) < min_push_m:
        raise RuntimeError(f"quest calibrate: push the controller at least {min_push_m * 100:.0f} cm along the "
                           f"robot's +x before pressing the button (moved {np.linalg.norm(x) * 100:.1f} cm)")
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(HEADSET_UP, x), HEADSET_UP])  # rows: the base axes in headset coordinates


def write_calibration(rotation: np.ndarray, rig: str, lab: str) -> str:
    """Write `teleop.headset_to_base` for `rig` under the lab directory `lab`, where conf/teleop/quest.yaml loads it."""
    path = os.path.join(lab, "teleop", "quest_calibration", f"{rig}.yaml")
    rows = "\n".join(f"  - [{', '.join(f'{v:.6f}' for v in row)}]" for row in rotation)
    return write_atomically(path, f"# @package teleop\n# Written by python -m diffusion_framework.env.teleop.quest "
                                  f"calibrate {rig}\nheadset_to_base:\n{rows}\n")


def _lines(args, stop: threading.Event):
    if args.source == "adb":
        return adb_lines(open_adb(args.serial, args.address), stop)
    return replay_lines(open_replay(args.source), stop)


def main(argv: list[str] | None = None) -> None:
    """`capture OUT.txt`: the live stream to a file until Ctrl-C; `calibrate RIG`, `install APK`: see the
    module doc."""
    parser = argparse.ArgumentParser(prog="python -m diffusion_framework.env.teleop.quest")
    parser.add_argument("command", choices=["capture", "calibrate", "install"])
    parser.add_argument("target", help="capture: the output file; calibrate: the rig's name; install: the APK")
    parser.add_argument("--source", default="adb", help="calibrate: adb or a capture file")
    parser.add_argument("--serial", default=None)
    parser.add_argument("--address", default=None, help="ip:port of the Quest over Wi-Fi")
    parser.add_argument("--lab-dir", default=None, help="default: lab/ (or $DIFFUSION_FRAMEWORK_LAB)")
    args = parser.parse_args(argv)
    if args.command == "install":
        install_apk(args.target, args.serial, args.address)
        print(f"{args.target} installed on the Quest")  # noqa: T201
        return
    stop = threading.Event()
    if args.command == "capture":
        args.source = "adb"
        _capture(_lines(args, stop), args.target)
        return
    print(CALIBRATE_PROMPT)  # noqa: T201
    rotation = calibrate_headset(parse_samples(_lines(args, stop)))
    stop.set()
    print(f"headset_to_base written to {write_calibration(rotation, args.target, args.lab_dir or lab_dir())}")  # noqa: T201


def _capture(lines, path: str) -> None:
    count = 0
    with open(path, "w") as f:
        try:
            for line in lines:
                f.write(line.rstrip("\r\n") + "\n")
                count += 1
        except KeyboardInterrupt:
            pass
    print(f"{count} lines written to {path}")  # noqa: T201


@dataclass
class QuestTeleopConfig:
    """teleop=quest: a Meta Quest controller through the oculus_reader app. `source`: `adb` (the headset
    by `serial`, the only device, or `address` ip:port over Wi-Fi) or a capture file replayed at its
    recorded timing. `hand`: right or left controller. `headset_to_base`: rows are the robot's base
    axes in the headset's frame (default: the operator stands behind the robot facing its +x;
    lab/teleop/quest_calibration/<rig>.yaml overrides it). Controller motion is scaled by
    `translation_scale`; each tick's target moves at most `max_step_m` / `max_step_rad`. The trigger's
    travel across `trigger_range` closes the gripper. No data for `stale_s`: the arm holds."""

    _target_: str = "diffusion_framework.env.teleop.quest.QuestTeleop"
    source: str = "adb"
    serial: str | None = None
    address: str | None = None
    hand: str = "right"
    headset_to_base: list[Any] = field(  # 3 rows of 3; checked when built
        default_factory=lambda: [[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    translation_scale: float = 1.0
    max_step_m: float = 0.03
    max_step_rad: float = 0.2
    trigger_range: list[float] = field(default_factory=lambda: [0.05, 0.95])
    clutch_button: str = "B"
    record_button: str = "A"
    discard_button: str = "RJ"
    stale_s: float = 0.2
    discard_failed: bool = False
    realtime: bool = True


if __name__ == "__main__":
    main()
