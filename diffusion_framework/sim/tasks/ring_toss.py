"""RingToss (Table I): place the red ring onto a white peg, then the yellow ring.

The rings are short thick bands of 16 boxes: flat walls a two-finger pinch holds, 3 cm thick so the
fast-closing fingers cannot pass through them in one physics step. The expert grasps one by its rim
(`grasp_point`, the TCP 1 cm above the table: the env's workspace floor) and lowers it over the peg
(`insert_depth`: let go with the ring's bottom ~7 cm up, above a ring already there); the peg stands
welded to the table on a round base.
"""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec, Part, band_parts
from diffusion_framework.sim.tasks import PlaceStep, Task, register_task
from diffusion_framework.sim.tasks.base import sample_separated

RING_RADIUS, RING_WALL, RING_HEIGHT = 0.06, 0.03, 0.04  # mean radius, wall, height: inner radius 0.045
PEG_RADIUS, PEG_TOP, BASE_RADIUS, BASE_TOP = 0.008, 0.13, 0.075, 0.012  # heights above the table
WHITE = (0.95, 0.95, 0.95, 1.0)


def _ring(name: str, rgba) -> ObjectSpec:
    return ObjectSpec(name, "compound", (), rgba, mass=0.03, parts=band_parts(RING_RADIUS, RING_WALL, RING_HEIGHT),
                      grasp_point=(0.0, RING_RADIUS, 0.01 - RING_HEIGHT / 2))


@register_task
class RingToss(Task):
    name = "ring_toss"
    objects = (
        _ring("red_ring", (0.85, 0.1, 0.1, 1.0)),
        _ring("yellow_ring", (0.95, 0.8, 0.1, 1.0)),
        ObjectSpec("peg", "compound", (), WHITE, mass=0.5, fixed=True, insert_depth=PEG_TOP - 0.064, parts=(
            Part("cylinder", (BASE_RADIUS, BASE_TOP / 2), pos=(0.0, 0.0, BASE_TOP / 2), rgba=(0.6, 0.6, 0.62, 1.0)),
            Part("cylinder", (PEG_RADIUS, (PEG_TOP - BASE_TOP) / 2), pos=(0.0, 0.0, (PEG_TOP + BASE_TOP) / 2)),
        )),
    )
    steps = (PlaceStep("red_ring", "peg"), PlaceStep("yellow_ring", "peg"))

    def sample_layout(self, rng: np.random.Generator):
        order = [("peg", 0.08), ("red_ring", 0.085), ("yellow_ring", 0.085)]
        xy = sample_separated(rng, order, self.table_low, self.table_high)
        return {n: (p, 0.0 if n == "peg" else float(rng.uniform(-np.pi, np.pi))) for n, p in xy.items()}

    def step_done(self, sim, step: PlaceStep) -> bool:
        """The ring is around the peg (its centre within inner radius - peg radius of the axis), low on
        it (its bottom within two ring heights of the base) and the gripper has let go."""
        ring, peg = sim.object_pos(step.obj), sim.object_pos(step.receptacle)
        base_top = peg[2] - sim.object_spec(step.receptacle).centre_z + BASE_TOP
        around = np.linalg.norm(ring[:2] - peg[:2]) < RING_RADIUS - RING_WALL / 2 - PEG_RADIUS
        low = ring[2] - RING_HEIGHT / 2 < base_top + 2 * RING_HEIGHT
        return bool(around and low and not sim.fingers_touch(step.obj))
