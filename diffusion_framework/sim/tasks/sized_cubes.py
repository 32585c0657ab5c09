"""Shared by the size tasks (PickSmall, PickBig, PickBigV2, WhichCube): cubes that differ only in size."""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec
from diffusion_framework.sim.tasks.base import Task, sample_separated

CUBE_DENSITY = 700.0  # kg/m^3, wood-like
# clearance radius around a cube's centre: two cubes stand >= 0.104 m apart, so an open finger beside
# one (FINGER_TRAVEL + its thickness, 0.057 m out) clears the other's half-diagonal (<= 0.045 m)
CUBE_CLEARANCE = 0.052
PLATE = ObjectSpec("plate", "cylinder", (0.075, 0.004), (0.96, 0.96, 0.94, 1.0), mass=0.3)
BLUE = (0.2, 0.45, 0.8, 1.0)


def cube(name: str, half: float, rgba=BLUE) -> ObjectSpec:
    """A cube of half-size `half` (m) whose mass follows its volume (at least 20 g)."""
    return ObjectSpec(name, "box", (half, half, half), tuple(rgba), mass=max(0.02, CUBE_DENSITY * (2 * half) ** 3))


THREE_CUBES = (cube("cube_small", 0.012), cube("cube_medium", 0.021), cube("cube_large", 0.03))


def cube_names(task: Task) -> list[str]:
    """The task's cubes (boxes with three equal sides), in `objects` order."""
    return [o.name for o in task.objects if o.kind == "box" and len(set(o.size)) == 1]


def shuffled_layout(rng: np.random.Generator, task: Task, fixtures: list[tuple[str, float]]) -> dict:
    """Fixtures (flat receptacles, with their clearance radii, yaw 0) and the cubes on free spots.

    The cubes' spots are drawn first as anonymous slots and then dealt out in a random order, so a
    cube's place says nothing about its size."""
    cubes = cube_names(task)
    slots = [(f"slot{i}", CUBE_CLEARANCE) for i in range(len(cubes))]
    xy = sample_separated(rng, fixtures + slots, task.table_low, task.table_high)
    layout = {name: (xy[name], 0.0) for name, _ in fixtures}
    for name, slot in zip(cubes, rng.permutation(len(cubes))):
        layout[name] = (xy[f"slot{slot}"], float(rng.uniform(-np.pi / 4, np.pi / 4)))
    return layout


class PickBySize(Task):
    """One target cube (the first PlaceStep's object) onto the plate; the other cubes must stay off it."""

    def sample_layout(self, rng: np.random.Generator):
        # plate-to-cube distance >= plate radius + open finger: the fingers never touch the plate
        return shuffled_layout(rng, self, [("plate", 0.085)])

    def is_success(self, sim) -> bool:
        target = self.steps[0].obj
        return super().is_success(sim) and not any(
            self.on_plate(sim, c) for c in cube_names(self) if c != target)

    @staticmethod
    def on_plate(sim, name: str) -> bool:
        """`name`'s centre is over the plate and its bottom is off the table."""
        p, r = sim.object_pos(name), sim.object_pos("plate")
        bottom = p[2] - sim.object_spec(name).half_height
        return bool(np.linalg.norm(p[:2] - r[:2]) < PLATE.size[0] and bottom > 0.5 * PLATE.half_height)
