"""The task's scripted expert as a teleoperator (generates demonstrations in the simulation)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop.base import Teleop, TeleopCommand, TeleopEvent
from diffusion_framework.sim.world import SimWorld


class InjectedNoise:
    """Noise injection into the demonstrator's commands (DART, Laskey et al. 2017).

    The executed target is pushed off the expert's path by a smooth random offset: every `time_s`
    it heads for a new random offset (normal, `std_m` per axis), reached with a time constant of
    `time_s / 2`. The expert scales it (`ExpertCommand.noise_scale`): full while travelling,
    fading out on the way down to a grasp or placement, none while the fingers act. The recorded
    action stays the expert's own command, so the demonstrations show the arm off its path and
    the way back, which a policy needs after its own small errors.
    """

    def __init__(self, std_m: float, time_s: float, control_period: float, rng: np.random.Generator):
        if not (std_m >= 0 and time_s > 0):
            raise ValueError(f"teleop: need noise_std_m >= 0 and noise_time_s > 0, got {std_m} and {time_s}")
        self.std_m = float(std_m)
        self.ticks_per_goal = max(1, round(time_s / control_period))
        self.gain = 1.0 - np.exp(-control_period / (time_s / 2))
        self.rng = rng
        self.offset, self.goal = np.zeros(3), np.zeros(3)
        self._ticks = 0

    def __call__(self, scale: float) -> np.ndarray | None:
        """This tick's offset times `scale` (None when the noise is off)."""
        if self.std_m == 0:
            return None
        if self._ticks % self.ticks_per_goal == 0:
            self.goal = self.rng.normal(0.0, self.std_m, 3)
        self._ticks += 1
        self.offset = self.offset + self.gain * (self.goal - self.offset)
        return float(scale) * self.offset


class ScriptedTeleop(Teleop):
    """Emits START on its first read, then the expert's targets, then SAVE once the expert is done.

    The expert reads the true object poses from the simulation, like a person looking at the table.
    `noise_std_m` > 0 injects noise into the executed targets (`InjectedNoise`); the recorded
    actions stay the expert's. `return_home=False` ends each demonstration once the task is done
    and the arm has risen clear of it, as a person would press save, instead of after the way home.
    """

    reads_sim_world = True

    def __init__(self, world: SimWorld, pwm: GripperPWM, control_period: float, *, noise_std_m: float,
                 noise_time_s: float, return_home: bool, discard_failed: bool):
        self.world = world
        self.pwm = pwm
        self.control_period = control_period
        self.noise_std_m, self.noise_time_s = float(noise_std_m), float(noise_time_s)
        self.return_home = bool(return_home)
        self.discard_failed = bool(discard_failed)
        self.reset(0)  # sets the episode's expert, noise and start flag; collection resets each episode

    def reset(self, seed: int | None = None) -> None:
        self._seed = seed if seed is not None else self._seed + 1
        self._expert = self.world.expert(self._seed, return_home=self.return_home)
        self._noise = InjectedNoise(self.noise_std_m, self.noise_time_s, self.control_period,
                                    np.random.default_rng([self._seed, 1]))
        self._started = False

    def read(self, robot_state: RobotState) -> TeleopCommand:
        cmd = self._expert.act(self.world.sim, self.control_period)
        events = set()
        if not self._started:
            events.add(TeleopEvent.START)
            self._started = True
        if cmd.done:
            events.add(TeleopEvent.SAVE)
        return TeleopCommand(np.concatenate([cmd.pos, cmd.rotvec]), self.pwm.from_closure(cmd.close),
                             frozenset(events), perturbation=self._noise(cmd.noise_scale))


@dataclass
class ScriptedTeleopConfig:
    """teleop=scripted: the task's expert (simulation only). `noise_std_m` > 0: noise injection, executed
    targets wander this far (m, per axis) off the expert's path, changing course every `noise_time_s`;
    the recorded actions stay the expert's. `return_home: false` ends a demonstration once the task is
    done and the arm has risen clear of it. `discard_failed`: failed episodes are not saved."""

    _target_: str = "diffusion_framework.env.teleop.scripted.ScriptedTeleop"
    noise_std_m: float = 0.0
    noise_time_s: float = 0.8
    return_home: bool = True
    discard_failed: bool = True
