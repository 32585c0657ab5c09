"""ShapeDistinguish (Table I): select the foam shape matching the drawn shape and put it on the plate.

Three foam shapes of one colour stand on the table: a disc (short cylinder), a cube and a bar (a
long box). A dark card lying flat shows one shape: a circle, a square or a rectangle. Every card
is in the scene (objects are fixed per task): the case decides which card lies on the table; the
other two lie stacked, centred, under the plate, which covers them from both cameras (the plate
always rests on two cards, so it looks the same in every case). The policy has to look at the card;
the expert and the success predicate know it from the episode's case (a policy that pushes the
plate off its stack uncovers the spare cards, and the scene alone no longer tells): success = the
matching shape on the plate, released, no other shape over it.
"""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec
from diffusion_framework.sim.tasks import PlaceStep, Task, register_task
from diffusion_framework.sim.tasks.base import sample_separated

FOAM = (0.95, 0.72, 0.25, 1.0)
INK = (0.08, 0.08, 0.1, 1.0)
SHAPES = ("circle", "square", "rectangle")  # card shape -> the foam shape MATCH[shape]
MATCH = {"circle": "foam_disc", "square": "foam_cube", "rectangle": "foam_bar"}
CARDS = tuple(f"card_{s}" for s in SHAPES)


@register_task
class ShapeDistinguish(Task):
    name = "shape_distinguish"
    objects = (
        ObjectSpec("foam_disc", "cylinder", (0.022, 0.02), FOAM, mass=0.03),
        ObjectSpec("foam_cube", "box", (0.02, 0.02, 0.02), FOAM, mass=0.03),
        ObjectSpec("foam_bar", "box", (0.034, 0.016, 0.02), FOAM, mass=0.03),
        ObjectSpec("card_circle", "cylinder", (0.03, 0.002), INK, mass=0.02),
        ObjectSpec("card_square", "box", (0.027, 0.027, 0.002), INK, mass=0.02),
        ObjectSpec("card_rectangle", "box", (0.04, 0.018, 0.002), INK, mass=0.02),
        ObjectSpec("plate", "cylinder", (0.07, 0.004), (0.96, 0.96, 0.94, 1.0), mass=0.3),
    )
    _shown: str | None = None  # the episode's card, set by initial_poses

    def sample_layout(self, rng: np.random.Generator):
        shown = SHAPES[int(rng.integers(len(SHAPES)))]
        order = [("plate", 0.08), (f"card_{shown}", 0.05)] + [(f, 0.045) for f in MATCH.values()]
        xy = sample_separated(rng, order, self.table_low, self.table_high)
        return {n: (p, 0.0 if n == "plate" else float(rng.uniform(-np.pi / 4, np.pi / 4))) for n, p in xy.items()}

    def initial_poses(self, case: int, rng: np.random.Generator):
        """The case's poses with the two unshown cards stacked under the plate (xyz poses); the
        episode's shown card is the case's (`shown_shape`)."""
        poses = super().initial_poses(case, rng)
        self._shown = next(s for s in SHAPES if f"card_{s}" in poses)
        plate_xy, z = poses["plate"][0], 0.0
        for card in (c for c in CARDS if c not in poses):
            h = self.object_spec(card).half_height
            poses[card] = (np.array([*plate_xy, z + h]), 0.0)
            z += 2 * h
        poses["plate"] = (np.array([*plate_xy, z + self.object_spec("plate").half_height]), 0.0)
        return poses

    def object_spec(self, name: str) -> ObjectSpec:
        return next(o for o in self.objects if o.name == name)

    def shown_shape(self) -> str:
        """The shape on the card of the episode's case (set when the episode's poses are drawn)."""
        if self._shown is None:
            raise RuntimeError("shape_distinguish: no episode yet (reset the world to a case first)")
        return self._shown

    def steps_in(self, sim) -> tuple[PlaceStep, ...]:
        return (PlaceStep(MATCH[self.shown_shape()], "plate"),)

    def is_success(self, sim) -> bool:
        """The matching shape on the plate (released) and no other shape over the plate."""
        step, = self.steps_in(sim)
        plate, radius = sim.object_pos("plate")[:2], sim.object_spec("plate").size[0]
        others_off = all(np.linalg.norm(sim.object_pos(f)[:2] - plate) > radius
                         for f in MATCH.values() if f != step.obj)
        return others_off and self.step_done(sim, step)
