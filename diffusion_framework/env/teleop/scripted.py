"""The task's scripted expert as a teleoperator (generates demonstrations in the simulation)."""
from __future__ import annotations

import numpy as np

from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop.base import Teleop, TeleopCommand, TeleopEvent
from diffusion_framework.sim.world import SimWorld


class ScriptedTeleop(Teleop):
    """Emits START on its first read, then the expert's targets, then SAVE once the expert is done.

    The expert reads the true object poses from the simulation, like a person looking at the table.
    """

    def __init__(self, world: SimWorld, pwm: GripperPWM, control_period: float, seed: int = 0):
        self.world = world
        self.pwm = pwm
        self.control_period = control_period
        self._seed = seed
        self._expert = None
        self._started = False

    def reset(self, seed: int | None = None) -> None:
        self._seed = self._seed + 1 if seed is None else seed
        self._expert = self.world.expert(self._seed)
        self._started = False

    def read(self, robot_state: RobotState) -> TeleopCommand:
        if self._expert is None:
            self.reset(self._seed)
        cmd = self._expert.act(self.world.sim, self.control_period)
        events = set()
        if not self._started:
            events.add(TeleopEvent.START)
            self._started = True
        if cmd.done:
            events.add(TeleopEvent.SAVE)
        return TeleopCommand(np.concatenate([cmd.pos, cmd.rotvec]), self.pwm.from_closure(cmd.close),
                             frozenset(events))
