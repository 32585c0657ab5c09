"""PickBigV2 (Table I): out of four same-coloured cubes pick the largest and place it on the plate."""
from __future__ import annotations

from diffusion_framework.sim.tasks import PlaceStep, register_task
from diffusion_framework.sim.tasks.sized_cubes import PLATE, PickBySize, cube


@register_task
class PickBigV2(PickBySize):
    name = "pick_big_v2"
    objects = (PLATE, cube("cube_xsmall", 0.012), cube("cube_small", 0.018), cube("cube_medium", 0.024),
               cube("cube_large", 0.031))
    steps = (PlaceStep("cube_large", "plate"),)
