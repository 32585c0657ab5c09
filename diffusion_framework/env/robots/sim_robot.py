"""The simulated arm: drives the mocap end-effector target and the finger actuators of a Simulation."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from diffusion_framework.data.contract import POSITION, ROTATION
from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState, finite_command
from diffusion_framework.sim.scene import FINGER_TRAVEL, PHYSICS_TIMESTEP
from diffusion_framework.sim.simulation import Simulation


GRIPPER_STATES = ("measured", "commanded")


@dataclass
class SimArmConfig:
    """robot=sim: the simulated 2-finger arm in end-effector space (mocap target, slide-joint fingers).
    `physics_timestep`: seconds per MuJoCo step; `gripper_pwm`: the servo range mapped onto the fingers.
    `gripper_state`: the PWM the state reports. `measured` (the default, which every figure in the
    README was measured with): read back from the finger opening, so a held object shows as a PWM
    short of closed. `commanded`: the PWM last commanded, as the paper's force-commanded gripper
    reports it, so the state does not tell whether an object is held."""

    physics_timestep: float = PHYSICS_TIMESTEP
    gripper_pwm: GripperPWM = field(default_factory=GripperPWM)
    gripper_state: str = "measured"

    def __post_init__(self):
        if not self.physics_timestep > 0:
            raise ValueError(f"env.robot.physics_timestep must be > 0 s, got {self.physics_timestep}")
        if self.gripper_state not in GRIPPER_STATES:
            raise ValueError(f"env.robot.gripper_state: expected one of {GRIPPER_STATES}, got {self.gripper_state!r}")


class SimRobot(Robot):
    """Targets are interpolated linearly from the current target to the new one by `at_time`, like a
    real controller's trajectory interpolation. The reported PWM is read back from the finger position
    (so a held object shows as a PWM short of fully closed), or with `gripper_state="commanded"` it is
    the commanded one.

    `command_latency_s` makes the arm lag its commands as a real controller does: a command sent at
    s takes effect at s + latency, and reaches its target at `at_time` + latency. `state_latency_s`
    makes its state arrive late: `get_state` reports what was measured that long ago, stamped now,
    as a robot's state stream stamped on receipt would. Simulated time must then advance through
    `step_until` (the env's SimClock does), which applies each delayed command at its time and
    measures the state at every physics step.
    """

    def __init__(self, sim: Simulation, pwm: GripperPWM | None = None, command_latency_s: float = 0.0,
                 state_latency_s: float = 0.0, gripper_state: str = "measured"):
        for name, value in (("command_latency_s", command_latency_s), ("state_latency_s", state_latency_s)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"SimRobot: {name} must be >= 0, got {value}")
        self.sim = sim
        self.pwm = pwm or GripperPWM()
        self.command_latency_s = float(command_latency_s)
        self.state_latency_s = float(state_latency_s)
        self.gripper_state = gripper_state
        self.connected = False
        self._delayed: deque[tuple[float, np.ndarray, float, float]] = deque()  # (apply_at, pose, pwm, at_time)
        # with a state latency: the states measured at each physics step, as far back as the latency
        self._measured: deque[RobotState] = deque(maxlen=int(state_latency_s / sim.model.opt.timestep) + 100)

    def connect(self) -> None:
        self.connected = True

    def _measure(self) -> RobotState:
        pos, rotvec = self.sim.eef_pose()
        opening = self.sim.finger_target() if self.gripper_state == "commanded" else self.sim.finger_opening()
        closure = 1.0 - opening / FINGER_TRAVEL
        return RobotState(self.sim.time, np.concatenate([pos, rotvec]), self.pwm.from_closure(closure))

    def get_state(self) -> RobotState:
        if not self.state_latency_s:
            return self._measure()
        now = self.sim.time
        self._forget_if_reset()
        if not self._measured:
            self._measured.append(self._measure())
        while len(self._measured) > 1 and self._measured[1].timestamp <= now - self.state_latency_s + 1e-9:
            self._measured.popleft()
        old = self._measured[0]
        return RobotState(now, old.eef_pose, old.gripper_pwm)

    def command(self, target_pose: np.ndarray, gripper_pwm: float, at_time: float) -> None:
        target_pose, gripper_pwm = finite_command(target_pose, gripper_pwm)
        if self.command_latency_s == 0:
            self._apply(target_pose, gripper_pwm, at_time)
            return
        self._forget_if_reset()
        self._delayed.append((self.sim.time + self.command_latency_s, target_pose, float(gripper_pwm),
                              float(at_time) + self.command_latency_s))

    def _apply(self, target_pose: np.ndarray, gripper_pwm: float, at_time: float) -> None:
        self.sim.set_eef_target(target_pose[POSITION], target_pose[ROTATION], at_time)
        self.sim.set_finger_opening((1.0 - self.pwm.to_closure(gripper_pwm)) * FINGER_TRAVEL)

    def step_until(self, t: float) -> None:
        """Advance the simulation to `t`, applying each delayed command when its time comes."""
        self._forget_if_reset()
        while self._delayed and self._delayed[0][0] <= t + 1e-9:
            apply_at, pose, pwm, at_time = self._delayed.popleft()
            self._advance(apply_at)
            self._apply(pose, pwm, at_time)
        self._advance(t)

    def _advance(self, t: float) -> None:
        if not self.state_latency_s:
            self.sim.step_until(t)
            return
        dt = self.sim.model.opt.timestep
        while self.sim.time < t - 0.5 * dt:
            self.sim.step_until(self.sim.time + dt)
            self._measured.append(self._measure())

    def _forget_if_reset(self) -> None:
        """Drop the delayed commands and measured states of an episode the simulation was reset from
        (its clock went back)."""
        now = self.sim.time
        if self._delayed and self._delayed[-1][0] > now + self.command_latency_s + 1e-9:
            self._delayed.clear()
        if self._measured and self._measured[-1].timestamp > now + 1e-9:
            self._measured.clear()

    def stop(self) -> None:
        self._delayed.clear()
        self.sim.hold()

    def close(self) -> None:
        self.connected = False
