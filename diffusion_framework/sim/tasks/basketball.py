"""Basketball (Table I): pick up a tennis ball and place it into a toy basketball hoop.

The hoop is welded to the table: a rim on a post over a base plate, with a net cup hanging under
the rim; a ball let go above the rim drops through it and comes to rest in the cup.
"""
from __future__ import annotations

import numpy as np

from diffusion_framework.sim.scene import ObjectSpec, Part, ring_parts
from diffusion_framework.sim.tasks import PlaceStep, Task, register_task

BALL_RADIUS = 0.033
RIM_RADIUS, RIM_TUBE, RIM_Z = 0.062, 0.005, 0.17  # rim centre line, tube radius, height above the table
CUP_RADIUS, CUP_FLOOR_Z = RIM_RADIUS - RIM_TUBE, 0.09  # the net cup's inner radius and floor top
NET_RGBA, POST_RGBA = (0.95, 0.95, 0.95, 1.0), (0.2, 0.2, 0.25, 1.0)


def _hoop_parts() -> tuple[Part, ...]:
    """Parts drawn with the table at z = 0 and the rim centred over the origin; the post stands behind
    (-x, away from the global camera)."""
    post_x = -(RIM_RADIUS + 0.04)
    wall_h = (RIM_Z - CUP_FLOOR_Z) / 2
    net = tuple(Part("box", (0.012, 0.002, wall_h), pos=((CUP_RADIUS + 0.002) * np.cos(a),
                                                        (CUP_RADIUS + 0.002) * np.sin(a), CUP_FLOOR_Z + wall_h),
                     yaw=float(np.degrees(a)) + 90.0, rgba=NET_RGBA)
                for a in np.linspace(0.0, 2 * np.pi, 12, endpoint=False))
    return (
        *ring_parts(RIM_RADIUS, RIM_TUBE, n=16, z=RIM_Z),
        *net,
        Part("cylinder", (CUP_RADIUS + 0.004, 0.003), pos=(0.0, 0.0, CUP_FLOOR_Z - 0.003), rgba=NET_RGBA),
        Part("cylinder", (0.01, (RIM_Z - 0.008) / 2), pos=(post_x, 0.0, (RIM_Z + 0.008) / 2), rgba=POST_RGBA),
        Part("box", (0.02, 0.008, RIM_TUBE), pos=(post_x + 0.02, 0.0, RIM_Z), rgba=POST_RGBA),
        Part("box", (0.085, 0.075, 0.004), pos=(post_x + 0.065, 0.0, 0.004), rgba=POST_RGBA),
    )


@register_task
class Basketball(Task):
    name = "basketball"
    objects = (
        ObjectSpec("ball", "sphere", (BALL_RADIUS,), (0.8, 0.92, 0.2, 1.0), mass=0.058),
        ObjectSpec("hoop", "compound", (), (0.95, 0.4, 0.1, 1.0), mass=1.0, parts=_hoop_parts(), fixed=True),
    )
    steps = (PlaceStep("ball", "hoop"),)

    def sample_layout(self, rng: np.random.Generator):
        hoop = rng.uniform((0.0, -0.16), (0.08, 0.16))
        while True:
            ball = rng.uniform(self.table_low, self.table_high)
            if np.linalg.norm(ball - hoop) > 0.17 and np.linalg.norm(ball - (hoop - (0.1, 0.0))) > 0.17:
                return {"hoop": (hoop, 0.0), "ball": (ball, 0.0)}

    def step_done(self, sim, step: PlaceStep) -> bool:
        """The ball lies in the net cup under the rim and the gripper has let go."""
        hoop, ball = sim.object_spec(step.receptacle), sim.object_pos(step.obj)
        r = sim.object_pos(step.receptacle)
        floor = r[2] - hoop.centre_z + CUP_FLOOR_Z  # the hoop's drawing frame has the table at z = 0
        inside = np.linalg.norm(ball[:2] - r[:2]) < CUP_RADIUS
        in_cup = floor < ball[2] - BALL_RADIUS + 0.005 < floor + 0.02
        return bool(inside and in_cup and not sim.fingers_touch(step.obj))
