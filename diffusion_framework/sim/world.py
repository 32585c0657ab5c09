"""A task living in a simulation: reset to a case, ask for success, get the scripted expert."""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.expert import ScriptedExpert
from diffusion_framework.sim.scene import FINGER_TRAVEL, PHYSICS_TIMESTEP, CameraPlacement, SceneSpec
from diffusion_framework.sim.simulation import Simulation
from diffusion_framework.sim.tasks import Task, make_task


class SimWorld:
    """Owns the `Simulation` of one task; what `RobotEnv` calls "the world" in simulation."""

    def __init__(self, task: Task, image_size=(96, 96), render: bool = True,
                 global_camera: CameraPlacement | None = None, timestep: float = PHYSICS_TIMESTEP):
        self.task = task
        spec = SceneSpec(objects=task.objects, image_size=tuple(int(v) for v in image_size), timestep=timestep,
                         global_camera=global_camera or CameraPlacement())
        self.sim = Simulation(spec, render=render)
        self.case: int | None = None

    def reset(self, case: int, seed: int) -> None:
        """Place the objects of `case` (with seeded per-episode jitter) and home the gripper; t = 0."""
        self.case = case
        self.sim.reset(self.task.initial_poses(case, np.random.default_rng(seed)))

    def is_success(self) -> bool:
        return self.task.is_success(self.sim)

    def expert(self, seed: int, return_home: bool = True) -> ScriptedExpert:
        return ScriptedExpert(self.task, np.random.default_rng([seed, 7]), return_home=return_home)

    def close(self) -> None:
        self.sim.close()


def run_expert_episode(world: SimWorld, case: int, seed: int, control_hz: float = 10.0) -> tuple[bool, float]:
    """Roll the expert out directly on the simulation (no env); returns (success, duration_s)."""
    world.reset(case, seed)
    expert, sim, dt = world.expert(seed), world.sim, 1.0 / control_hz
    while sim.time < world.task.time_limit_s:
        cmd = expert.act(sim, dt)
        sim.set_eef_target(cmd.pos, cmd.rotvec, sim.time + dt)
        sim.set_finger_opening((1.0 - cmd.close) * FINGER_TRAVEL)
        sim.step_until(sim.time + dt)
        if cmd.done:
            break
    return world.is_success(), sim.time
