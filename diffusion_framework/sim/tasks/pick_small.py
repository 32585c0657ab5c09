"""PickSmall (Table I): out of three same-coloured cubes pick the smallest and place it on the plate."""
from __future__ import annotations

from diffusion_framework.sim.tasks import PlaceStep, register_task
from diffusion_framework.sim.tasks.sized_cubes import PLATE, THREE_CUBES, PickBySize


@register_task
class PickSmall(PickBySize):
    name = "pick_small"
    objects = (PLATE, *THREE_CUBES)
    steps = (PlaceStep("cube_small", "plate"),)
