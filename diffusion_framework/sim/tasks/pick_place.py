"""PickPlace (Table I): grab a bottle and place it into a paper-plate receptacle."""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec
from diffusion_framework.sim.tasks import PlaceStep, Task, register_task
from diffusion_framework.sim.tasks.base import sample_separated


@register_task
class PickPlace(Task):
    name = "pick_place"
    objects = (
        ObjectSpec("bottle", "cylinder", (0.02, 0.05), (0.15, 0.45, 0.85, 1.0), mass=0.12),
        ObjectSpec("plate", "cylinder", (0.075, 0.004), (0.96, 0.96, 0.94, 1.0), mass=0.3),
    )
    steps = (PlaceStep("bottle", "plate"),)

    def sample_layout(self, rng: np.random.Generator):
        xy = sample_separated(rng, [("plate", 0.085), ("bottle", 0.08)], self.table_low, self.table_high)
        return {"plate": (xy["plate"], 0.0), "bottle": (xy["bottle"], float(rng.uniform(-np.pi, np.pi)))}
