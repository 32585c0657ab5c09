"""BlockPick (Table I): the red cube to the red plate, then the green cube to the left plate.

"Left" is as seen from the global camera (camera_0): the smaller world y.
"""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec
from diffusion_framework.sim.tasks import PlaceStep, Task, register_task
from diffusion_framework.sim.tasks.base import sample_separated


@register_task
class BlockPick(Task):
    name = "block_pick"
    objects = (
        ObjectSpec("red_cube", "box", (0.02, 0.02, 0.02), (0.85, 0.1, 0.1, 1.0), mass=0.08),
        ObjectSpec("green_cube", "box", (0.02, 0.02, 0.02), (0.1, 0.7, 0.15, 1.0), mass=0.08),
        ObjectSpec("red_plate", "cylinder", (0.065, 0.004), (0.9, 0.45, 0.45, 1.0), mass=0.3),
        ObjectSpec("left_plate", "cylinder", (0.065, 0.004), (0.95, 0.95, 0.93, 1.0), mass=0.3),
    )
    steps = (PlaceStep("red_cube", "red_plate"), PlaceStep("green_cube", "left_plate"))

    def sample_layout(self, rng: np.random.Generator):
        order = [("red_plate", 0.075), ("left_plate", 0.075), ("red_cube", 0.05), ("green_cube", 0.05)]
        while True:
            xy = sample_separated(rng, order, self.table_low, self.table_high)
            if xy["left_plate"][1] < xy["red_plate"][1] - 0.05:  # the left plate is really on the left
                break
        return {n: (p, float(rng.uniform(-np.pi / 4, np.pi / 4)) if "cube" in n else 0.0) for n, p in xy.items()}
