"""WhichCube (Table I): place three pink cubes onto their corresponding identity cards.

The cubes differ only in size. Each card is a thin white box whose footprint is its cube's
footprint plus a 15 mm border, so a card's size tells which cube it is for (all cards look alike
otherwise). Success: every cube rests on its own card, its centre inside the card's half extents.
"""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec
from diffusion_framework.sim.tasks import PlaceStep, register_task
from diffusion_framework.sim.tasks.base import Task
from diffusion_framework.sim.tasks.sized_cubes import cube, shuffled_layout

PINK = (0.95, 0.45, 0.7, 1.0)
HALVES = {"small": 0.012, "medium": 0.021, "large": 0.03}
CARD_BORDER = 0.015
CARD_HALF_THICKNESS = 0.002


def _card(size: str) -> ObjectSpec:
    half = HALVES[size] + CARD_BORDER
    return ObjectSpec(f"card_{size}", "box", (half, half, CARD_HALF_THICKNESS), (0.97, 0.97, 0.95, 1.0), mass=0.05)


@register_task
class WhichCube(Task):
    name = "which_cube"
    objects = (*(cube(f"cube_{s}", h, PINK) for s, h in HALVES.items()), *(_card(s) for s in HALVES))
    steps = tuple(PlaceStep(f"cube_{s}", f"card_{s}") for s in ("large", "medium", "small"))

    def sample_layout(self, rng: np.random.Generator):
        # a card keeps its half-diagonal (+1 cm) clear, a cube CUBE_CLEARANCE: no cube starts on a card
        cards = [(f"card_{s}", 0.01 + float(np.sqrt(2)) * (h + CARD_BORDER)) for s, h in HALVES.items()]
        return shuffled_layout(rng, self, [cards[i] for i in rng.permutation(len(cards))])

    def step_done(self, sim, step: PlaceStep) -> bool:
        """`step.obj` upright on its card, its centre inside the card's half extents, and let go."""
        obj, card = sim.object_spec(step.obj), sim.object_spec(step.receptacle)
        p, c = sim.object_pos(step.obj), sim.object_pos(step.receptacle)
        yaw = sim.object_yaw(step.receptacle)
        local = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]]) @ (p[:2] - c[:2])
        inside = bool(np.all(np.abs(local) < np.asarray(card.size[:2])))
        resting = abs((p[2] - obj.half_height) - (c[2] + card.half_height)) < 0.015
        return inside and resting and sim.object_upright(step.obj) > 0.8 and not sim.fingers_touch(step.obj)
