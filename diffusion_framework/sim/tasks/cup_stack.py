"""CupStack (Table I): stack the purple cup onto the blue one, then the unpainted cup on top.

The cups are modelled as solid upright cylinders of one size (no nesting): a stacked cup rests on
the top of the one below. The expert's place height follows the receptacle's current top, so the
second cup goes onto the purple cup wherever the first placement left it; on a receptacle as
narrow as a cup it places within a quarter radius of the centre, so the tower stays upright.
"""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec
from diffusion_framework.sim.tasks import PlaceStep, Task, register_task
from diffusion_framework.sim.tasks.base import sample_separated

CUP_SIZE = (0.03, 0.03)  # radius, half height (m); 60 mm across fits the 90 mm open gripper
CENTRE_TOL = 0.015  # a stacked cup's axis within this of the axis of the cup below (m)
REST_TOL = 0.01  # its bottom within this of the top of the cup below (m)


@register_task
class CupStack(Task):
    name = "cup_stack"
    objects = (
        ObjectSpec("blue_cup", "cylinder", CUP_SIZE, (0.15, 0.3, 0.85, 1.0), mass=0.06),
        ObjectSpec("purple_cup", "cylinder", CUP_SIZE, (0.55, 0.2, 0.7, 1.0), mass=0.06),
        ObjectSpec("unpainted_cup", "cylinder", CUP_SIZE, (0.93, 0.88, 0.76, 1.0), mass=0.06),
    )
    steps = (PlaceStep("purple_cup", "blue_cup"), PlaceStep("unpainted_cup", "purple_cup"))

    def sample_layout(self, rng: np.random.Generator):
        xy = sample_separated(rng, [(o.name, 0.065) for o in self.objects], self.table_low, self.table_high)
        return {n: (p, 0.0) for n, p in xy.items()}

    def step_done(self, sim, step: PlaceStep) -> bool:
        """`step.obj` stands upright, centred on the upright `step.receptacle` and resting on its top,
        and the gripper has let go."""
        obj, rec = sim.object_spec(step.obj), sim.object_spec(step.receptacle)
        p, r = sim.object_pos(step.obj), sim.object_pos(step.receptacle)
        centred = np.linalg.norm(p[:2] - r[:2]) < CENTRE_TOL
        resting = abs((p[2] - obj.half_height) - (r[2] + rec.half_height)) < REST_TOL
        upright = min(sim.object_upright(step.obj), sim.object_upright(step.receptacle)) > 0.95
        return bool(centred and resting and upright and not sim.fingers_touch(step.obj))

    def is_success(self, sim) -> bool:
        """The tower blue < purple < unpainted, the blue cup on the table."""
        blue = sim.object_pos("blue_cup")[2] - sim.object_spec("blue_cup").half_height
        return abs(blue) < REST_TOL and super().is_success(sim)
