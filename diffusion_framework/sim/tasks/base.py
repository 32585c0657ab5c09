"""Task = objects + seeded cases (initial conditions) + a sequence of pick-and-place steps.

A concrete task declares `objects`, `steps` (object -> receptacle, in order) and `sample_layout`;
the scripted expert and the success predicate follow from the steps (`steps_in(sim)`, which a task
whose steps depend on what the scene shows overrides), so a new task is one small file plus one
config.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec

Layout = dict[str, tuple[np.ndarray, float]]  # object name -> (xy, yaw)


@dataclass(frozen=True)
class PlaceStep:
    """Put `obj` onto `receptacle` (a plate: any object whose top the first one should rest on)."""

    obj: str
    receptacle: str


class Task(ABC):
    """Base class of simulated tasks. Subclasses register with `@register_task`."""

    name: ClassVar[str]
    objects: ClassVar[tuple[ObjectSpec, ...]]
    steps: ClassVar[tuple[PlaceStep, ...]]
    table_low: ClassVar[tuple[float, float]] = (-0.14, -0.24)
    table_high: ClassVar[tuple[float, float]] = (0.14, 0.24)

    def __init__(self, *, n_cases: int, time_limit_s: float, case_seed: int, jitter_m: float, jitter_yaw: float):
        """The values come from the task's config (conf/task/<name>.yaml), their only copy."""
        if n_cases < 1:
            raise ValueError(f"task {self.name}: n_cases must be >= 1, got {n_cases}")
        self.n_cases = int(n_cases)
        self.case_seed = int(case_seed)
        self.jitter_m = float(jitter_m)
        self.jitter_yaw = float(jitter_yaw)
        self.time_limit_s = float(time_limit_s)
        self._layouts = [self.sample_layout(np.random.default_rng([self.case_seed, c])) for c in range(n_cases)]

    # ---- cases ----------------------------------------------------------------------------------
    @abstractmethod
    def sample_layout(self, rng: np.random.Generator) -> Layout:
        """One initial condition: where every object stands (xy on the table) and its yaw."""

    def case_layout(self, case: int) -> Layout:
        """The fixed initial condition of `case` (the same every time)."""
        if not 0 <= case < self.n_cases:
            raise ValueError(f"task {self.name}: case {case} out of range 0..{self.n_cases - 1}")
        return self._layouts[case]

    def initial_poses(self, case: int, rng: np.random.Generator) -> Layout:
        """`case_layout(case)` with the small per-episode placement noise a person would make."""
        return {name: (np.asarray(xy, float) + rng.uniform(-self.jitter_m, self.jitter_m, 2),
                       yaw + rng.uniform(-self.jitter_yaw, self.jitter_yaw))
                for name, (xy, yaw) in self.case_layout(case).items()}

    # ---- success ----------------------------------------------------------------------------------
    def step_done(self, sim, step: PlaceStep) -> bool:
        """`step.obj` stands upright on `step.receptacle` (a plate: a cylinder, `size[0]` its radius)
        and the gripper has let go. Tasks with other receptacles (pegs, cups) override this."""
        obj, rec = sim.object_spec(step.obj), sim.object_spec(step.receptacle)
        p, r = sim.object_pos(step.obj), sim.object_pos(step.receptacle)
        inside = np.linalg.norm(p[:2] - r[:2]) < rec.size[0] - 0.01
        resting = abs((p[2] - obj.half_height) - (r[2] + rec.half_height)) < 0.015
        return bool(inside and resting and sim.object_upright(step.obj) > 0.8 and not sim.fingers_touch(step.obj))

    def steps_in(self, sim) -> tuple[PlaceStep, ...]:
        """The steps for the scene as it stands: `steps`, unless a task's steps depend on what it shows."""
        return self.steps

    def is_success(self, sim) -> bool:
        return all(self.step_done(sim, s) for s in self.steps_in(sim))


def sample_separated(rng: np.random.Generator, names_min_dist: list[tuple[str, float]], low, high,
                     max_tries: int = 10_000) -> dict[str, np.ndarray]:
    """Rejection-sample xy positions in the box [low, high]; each name keeps its own clearance radius."""
    placed: dict[str, tuple[np.ndarray, float]] = {}
    for name, radius in names_min_dist:
        for _ in range(max_tries):
            xy = rng.uniform(low, high)
            if all(np.linalg.norm(xy - q) >= radius + rq for q, rq in placed.values()):
                placed[name] = (xy, radius)
                break
        else:
            raise RuntimeError(f"could not place {name!r} with clearance {radius} in {low}..{high}")
    return {n: xy for n, (xy, _) in placed.items()}
