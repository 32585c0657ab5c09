"""robot=franka: a Franka arm (Panda/FR3) and its hand over franky-control (libfranka's protocol).

The arm runs franky's Cartesian impedance tracking controller for as long as it is connected: one
torque-level motion that reads the newest reference every 1 kHz cycle. A thread of this adapter
publishes that reference at `stream_hz`, interpolated along the segment from where the reference
was when a command came to the command's target at its `at_time` (wall clock), with the segment's
velocity as the twist feedforward. So a command is reached by its time on the env's clock whatever
the robot's clock does, a stream of 10 Hz targets becomes one continuous motion (no per-command
re-planning to a stop), and a stream that stops or jumps leaves the torques continuous.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from diffusion_framework.common.optional import require
from diffusion_framework.common.rotation import quat_to_rotvec, rotvec_to_quat
from diffusion_framework.data.contract import POSITION, ROTATION
from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState
from diffusion_framework.env.robots.segment import Segment

log = logging.getLogger(__name__)


@dataclass
class FrankaConfig:
    """robot=franka. `host`: the arm's FCI address. `relative_dynamics_factor` (0, 1]: franky's global
    velocity/acceleration/jerk scale, and the share of franky's Cartesian velocity limits the
    reference may move at. Stiffness: N/m and Nm/rad of the impedance controller. `stream_hz`: how
    often the reference is published. `realtime_kernel`: refuse to run without a PREEMPT_RT kernel
    (libfranka's default; false for franky-sim or a trial run). Gripper: the Franka Hand's speed (m/s),
    grasp force (N) and the width change (m) worth a new gripper command."""

    _target_: str = "diffusion_framework.env.robots.franka.FrankaRobot"
    host: str = "172.16.0.2"
    relative_dynamics_factor: float = 0.1
    translational_stiffness: float = 2000.0
    rotational_stiffness: float = 100.0
    stream_hz: float = 200.0
    realtime_kernel: bool = True
    gripper_speed_m_s: float = 0.05
    gripper_force_n: float = 20.0
    gripper_deadband_m: float = 0.002
    gripper_pwm: GripperPWM = field(default_factory=GripperPWM)

    def __post_init__(self):
        if not 0 < self.relative_dynamics_factor <= 1:
            raise ValueError(f"env.robot.relative_dynamics_factor must be in (0, 1], got {self.relative_dynamics_factor}")
        for name in ("translational_stiffness", "rotational_stiffness", "stream_hz", "gripper_speed_m_s",
                     "gripper_force_n"):
            if not getattr(self, name) > 0:
                raise ValueError(f"env.robot.{name} must be > 0, got {getattr(self, name)}")


class FrankaError(RuntimeError):
    """The arm is unreachable, or its controller stopped (a reflex); the message is one line."""


def affine_to_pose(affine) -> np.ndarray:
    """A franky Affine -> x y z + rotation vector."""
    x, y, z, w = np.asarray(affine.quaternion, float).ravel()
    return np.concatenate([np.asarray(affine.translation, float).ravel(), quat_to_rotvec(np.array([w, x, y, z]))])


def pose_to_affine(franky, pose: np.ndarray):
    w, x, y, z = rotvec_to_quat(pose[ROTATION])
    return franky.Affine(np.asarray(pose[POSITION], float), np.array([x, y, z, w]))


class FrankaRobot(Robot):
    """The `Robot` adapter (settings: `FrankaConfig`). `command` retargets the streamed reference and
    hands the hand a non-blocking move or grasp; `get_state` reads the last state franky received,
    stamped on receipt (unix time, the env's wall clock); `stop` holds the reference where the arm is
    (recovering the controller if a reflex stopped it); `close` ramps the torques down."""

    def __init__(self, **settings):
        self.config = FrankaConfig(**settings)
        self.pwm = self.config.gripper_pwm
        self.host = self.config.host
        self._franky = self._robot = self._gripper = self._motion = self._grip_future = None
        self._segment: Segment | None = None
        self._grip_sent: float | None = None
        self._grip_want: float | None = None
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._streamer: threading.Thread | None = None

    def _fail(self, what: str, err: BaseException) -> FrankaError:
        return FrankaError(f"franka {self.host}: {what} ({type(err).__name__}: {' '.join(str(err).split())})")

    def connect(self) -> None:
        franky, cfg = require("franky", "franka", "robot=franka"), self.config
        self._franky = franky
        realtime = franky.RealtimeConfig.Enforce if cfg.realtime_kernel else franky.RealtimeConfig.Ignore
        try:
            self._robot = franky.Robot(self.host, relative_dynamics_factor=cfg.relative_dynamics_factor,
                                       realtime_config=realtime)
            self._gripper = franky.Gripper(self.host)
        except Exception as err:  # noqa: BLE001 - libfranka's network, realtime and version errors
            raise self._fail("cannot connect: check the network (ping it; the workstation on the arm's subnet), "
                             "that FCI is activated in Desk and the brakes are open", err) from None
        self._robot.recover_from_errors()
        self._max_m_s = cfg.relative_dynamics_factor * self._robot.translation_velocity_limit.get()
        self._max_rad_s = cfg.relative_dynamics_factor * self._robot.rotation_velocity_limit.get()
        self._start_tracking()
        self._closing.clear()
        self._streamer = threading.Thread(target=self._stream, daemon=True, name="franka-reference")
        self._streamer.start()

    def _measured_pose(self) -> np.ndarray:
        return affine_to_pose(self._robot.current_pose.end_effector_pose)

    def _start_tracking(self) -> None:
        """A fresh impedance tracking motion, its reference where the arm is."""
        cfg, franky = self.config, self._franky
        motion = franky.CartesianImpedanceTrackingMotion(translational_stiffness=cfg.translational_stiffness,
                                                         rotational_stiffness=cfg.rotational_stiffness)
        pose = self._measured_pose()
        motion.set_reference(franky.CartesianReference(target=pose_to_affine(franky, pose)))
        self._robot.move(motion, asynchronous=True)
        self._motion, self._segment = motion, Segment.hold(pose, time.time())

    def _stream(self) -> None:
        """Publish the reference every 1 / stream_hz s, and hand the hand its newest width once it is free,
        until close()."""
        franky, period = self._franky, 1.0 / self.config.stream_hz
        next_t = time.time()
        while not self._closing.is_set():
            with self._lock:
                pose, linear, angular = self._segment.sample(time.time())
                self._motion.set_reference(franky.CartesianReference(
                    target=pose_to_affine(franky, pose), target_twist=franky.Twist(linear, angular)))
            self._grip()
            next_t = max(next_t + period, time.time())
            self._closing.wait(next_t - time.time())

    def _ensure_in_control(self) -> None:
        """Raise one line if the controller stopped (a reflex, a lost connection), after recovering
        the arm and restarting the controller where it is now."""
        if self._robot.is_in_control:
            return
        try:
            self._robot.join_motion(0.0)
            reason = "the motion ended"
        except Exception as err:  # noqa: BLE001 - the robot's reason for stopping the motion
            reason = " ".join(str(err).split())
        try:
            if not self._robot.recover_from_errors():
                raise FrankaError("automatic error recovery failed")
            with self._lock:
                self._start_tracking()
        except Exception as err:  # noqa: BLE001
            raise self._fail(f"the controller stopped ({reason}) and could not be restarted: "
                             "check the arm's lights and Desk", err) from None
        raise FrankaError(f"franka {self.host}: the controller stopped ({reason}); errors recovered, "
                          "the arm holds where it is")

    def get_state(self) -> RobotState:
        try:
            pose, width = self._measured_pose(), self._gripper.width
        except Exception as err:  # noqa: BLE001
            raise self._fail("reading the state failed", err) from None
        closure = 1.0 - width / self._gripper.max_width if self._gripper.max_width > 0 else 0.0
        return RobotState(time.time(), pose, self.pwm.from_closure(closure))

    def command(self, target_pose: np.ndarray, gripper_pwm: float, at_time: float) -> None:
        self._ensure_in_control()
        target = np.asarray(target_pose, float)
        with self._lock:
            self._segment = self._segment.retarget(target, time.time(), float(at_time), self._max_m_s,
                                                   self._max_rad_s)
        self._grip_want = (1.0 - self.pwm.to_closure(gripper_pwm)) * self._gripper.max_width  # the streamer sends it

    def _grip(self) -> None:
        """Head for the commanded width (m) unless the hand is there or still busy with its last
        command (never waits for it): opening moves, closing grasps (holding with the configured
        force whatever it closes on)."""
        cfg, width = self.config, self._grip_want
        if width is None or (self._grip_future is not None and not self._grip_future.wait(0.0)):
            return
        if self._grip_sent is not None and abs(width - self._grip_sent) < cfg.gripper_deadband_m:
            return
        if width < self._gripper.width:
            self._grip_future = self._gripper.grasp_async(width, cfg.gripper_speed_m_s, cfg.gripper_force_n,
                                                          epsilon_inner=1.0, epsilon_outer=1.0)
        else:
            self._grip_future = self._gripper.move_async(width, cfg.gripper_speed_m_s)
        self._grip_sent = width

    def stop(self) -> None:
        if self._robot is None:
            return
        try:
            if self._robot.is_in_control:
                with self._lock:
                    self._segment = Segment.hold(self._measured_pose(), time.time())
            else:
                self._ensure_in_control()
        except FrankaError as err:
            log.warning("%s", err)

    def close(self) -> None:
        if self._robot is None:
            return
        self._closing.set()
        if self._streamer is not None:
            self._streamer.join(timeout=2.0)
        try:
            if self._robot.is_in_control:
                self._robot.move(self._franky.TorqueStopMotion(), asynchronous=True)
            self._robot.join_motion(5.0)
        except Exception as err:  # noqa: BLE001 - closing: say what happened, release the rest
            log.warning("%s", self._fail("stopping the controller on close failed", err))
        self._robot = self._gripper = None
