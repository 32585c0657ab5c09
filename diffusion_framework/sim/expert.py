"""Scripted expert: a waypoint state machine over the true object poses.

For each `PlaceStep` of the task it approaches the object from above, descends, closes, lifts,
carries to above the receptacle, lowers, opens and retreats. Every episode draws its own speed,
pauses, grasp/place offsets and a smooth wobble from `rng`, so demonstrations differ the way a
person's do while staying successful. Outputs absolute end-effector targets (position + rotation
vector) and a gripper command in [0 = open, 1 = closed].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffusion_framework.sim.tasks.base import PlaceStep, Task

CARRY_CLEARANCE = 0.07  # above the tallest thing on the table while carrying
APPROACH_HEIGHT = 0.09  # above the grasp height before descending
GRASP_DEPTH = 0.035  # a tall object is grasped this far below its top; a short one at its centre
MIN_GRIP_HEIGHT = 0.02  # ... or lower, so that the fingers cover this much of a small object
FINGERTIP_FLOOR = 0.005  # but the fingertips stay this far above the object's bottom
FINGERTIP_BELOW_TCP = 0.002  # the fingertips' reach below the TCP (the finger geoms of sim/scene.py)
PLACE_SPREAD = 0.015  # placements land up to this far (per axis) off the receptacle's centre ...
PLACE_SPREAD_SHARE = 0.25  # ... or this share of its radius (size[0]) when that is less (stacking);
#   a compound receptacle (a hoop, a peg) takes PLACE_SPREAD, what its task was tuned with
TRAVEL_PHASES = ("approach", "carry", "home")  # moving between places, away from any contact


@dataclass
class ExpertCommand:
    pos: np.ndarray
    rotvec: np.ndarray
    close: float  # 0 open .. 1 closed
    done: bool
    # how far injected noise may push the arm now (0..1): 1 while travelling between places, fading
    # to 0 on the way down to a grasp or placement, 0 while the fingers act, lift or retreat
    noise_scale: float = 0.0


def _wrap_grasp_yaw(obj_yaw: float, symmetry: float) -> float:
    """The gripper yaw closest to 0 that is equivalent to the object's yaw under its symmetry."""
    return float((obj_yaw + symmetry / 2) % symmetry - symmetry / 2)


class ScriptedExpert:
    """Drives a `Simulation` through `task.steps_in(sim)`, read from the scene at the first tick;
    call `act(sim, dt)` once per control tick."""

    def __init__(self, task: Task, rng: np.random.Generator, return_home: bool = True):
        self.task = task
        self.rng = rng
        self.speed = rng.uniform(0.16, 0.26)  # m/s while travelling
        self.slow_speed = self.speed * rng.uniform(0.35, 0.5)  # descending/lifting near objects
        self.yaw_rate = rng.uniform(1.2, 2.0)  # rad/s
        self.wobble_scale = rng.uniform(0.001, 0.003)
        self._wobble = np.zeros(3)
        self.return_home = return_home  # else the demonstration ends raised above the last placement
        self._plan: list | None = None
        self._i = 0
        self._timer = 0.0
        self._pos: np.ndarray | None = None
        self._yaw = 0.0
        self._close = 0.0

    def _step_phases(self, step: PlaceStep):
        grasp_off = self.rng.uniform(-0.004, 0.004, 2)
        rec = next(o for o in self.task.objects if o.name == step.receptacle)
        spread = PLACE_SPREAD if rec.kind == "compound" else min(PLACE_SPREAD, PLACE_SPREAD_SHARE * rec.size[0])
        place_off = self.rng.uniform(-spread, spread, 2)
        ctx = {"step": step, "grasp_off": grasp_off, "place_off": place_off,
               "close_wait": self.rng.uniform(0.45, 0.8), "open_wait": self.rng.uniform(0.3, 0.6),
               "round_yaw": self.rng.uniform(-0.5, 0.5)}
        return [(p, ctx) for p in ("approach", "descend", "close", "lift", "carry", "lower", "open", "retreat")]

    def _make_plan(self, sim) -> list:
        plan = [phase for step in self.task.steps_in(sim) for phase in self._step_phases(step)]
        return plan + [("home", None)] if self.return_home else plan

    @property
    def done(self) -> bool:
        return self._plan is not None and self._i >= len(self._plan)

    # ---- geometry -----------------------------------------------------------------------------
    def _grasp_z(self, sim, name: str) -> float:
        return sim.object_pos(name)[2] + self._grasp_z_offset(sim.object_spec(name))

    def _carry_z(self, sim, step: PlaceStep) -> float:
        tallest = max(sim.object_pos(o.name)[2] + o.half_height for o in self.task.objects if o.name != step.obj)
        obj = sim.object_spec(step.obj)
        below_tcp = obj.half_height + self._grasp_z_offset(obj)  # TCP down to the carried bottom
        return tallest + below_tcp + CARRY_CLEARANCE

    @staticmethod
    def _grasp_z_offset(obj) -> float:
        """TCP height above the object's centre at the grasp."""
        if obj.grasp_point is not None:
            return obj.grasp_point[2]
        h = obj.half_height
        covering = min(0.0, h + FINGERTIP_BELOW_TCP - MIN_GRIP_HEIGHT)
        return max(h - GRASP_DEPTH, covering, FINGERTIP_FLOOR + FINGERTIP_BELOW_TCP - h)

    @staticmethod
    def _grasp_xy(sim, name: str) -> np.ndarray:
        """Where the TCP grasps object `name` (its centre unless it declares a grasp point)."""
        gp, xy = sim.object_spec(name).grasp_point, sim.object_pos(name)[:2]
        if gp is None:
            return xy
        c, s = np.cos(sim.object_yaw(name)), np.sin(sim.object_yaw(name))
        return xy + np.array([c * gp[0] - s * gp[1], s * gp[0] + c * gp[1]])


    def _place_z(self, sim, step: PlaceStep) -> float:
        rec, obj = sim.object_spec(step.receptacle), sim.object_spec(step.obj)
        top = sim.object_pos(step.receptacle)[2] + rec.half_height - rec.insert_depth
        return top + obj.half_height + self._grasp_z_offset(obj) + 0.006

    @staticmethod
    def _object_grasp_yaw(sim, name: str, ctx: dict) -> float:
        if sim.object_spec(name).grasp_point is not None:  # fingers close along the object's y axis
            return _wrap_grasp_yaw(sim.object_yaw(name), np.pi)
        if sim.object_spec(name).kind == "box":
            return _wrap_grasp_yaw(sim.object_yaw(name), np.pi / 2)
        return ctx["round_yaw"]  # round objects: any yaw works; a person picks one

    # ---- motion -------------------------------------------------------------------------------
    def _move(self, goal: np.ndarray, speed: float, dt: float, tol: float = 0.004) -> bool:
        delta = goal - self._pos
        dist = float(np.linalg.norm(delta))
        step = speed * dt
        self._pos = goal.copy() if dist <= step else self._pos + delta * (step / dist)
        return dist <= tol

    def _turn(self, goal_yaw: float, dt: float) -> bool:
        d = goal_yaw - self._yaw
        max_d = self.yaw_rate * dt
        self._yaw += float(np.clip(d, -max_d, max_d))
        return abs(d) < 0.02

    def act(self, sim, dt: float) -> ExpertCommand:
        if self._plan is None:
            self._plan = self._make_plan(sim)
            pos, rotvec = sim.eef_pose()
            self._pos, self._yaw = pos.copy(), float(rotvec[2])
        if not self.done:
            self._advance(sim, dt)
        # smooth, small hand wobble (an Ornstein-Uhlenbeck process), zero while fingers act
        self._wobble += -0.3 * self._wobble + self.rng.normal(0.0, self.wobble_scale, 3)
        moving = not self.done and self._plan[self._i][0] in TRAVEL_PHASES
        offset = self._wobble if moving else np.zeros(3)
        return ExpertCommand(self._pos + offset, np.array([0.0, 0.0, self._yaw]), self._close, self.done,
                             self._noise_scale(sim))

    def _noise_scale(self, sim) -> float:
        if self.done:
            return 0.0
        phase, ctx = self._plan[self._i]
        if phase in TRAVEL_PHASES:
            return 1.0
        if phase in ("descend", "lower"):  # the share of the way down still to go
            bottom = self._grasp_z(sim, ctx["step"].obj) if phase == "descend" else self._place_z(sim, ctx["step"])
            return float(np.clip((self._pos[2] - bottom) / APPROACH_HEIGHT, 0.0, 1.0))
        return 0.0

    def _advance(self, sim, dt: float) -> None:
        phase, ctx = self._plan[self._i]
        step = ctx["step"] if ctx else None
        reached = False
        if phase == "approach":
            goal = np.array([*(self._grasp_xy(sim, step.obj) + ctx["grasp_off"]),
                             self._grasp_z(sim, step.obj) + APPROACH_HEIGHT])
            goal[2] = max(goal[2], self._pos[2]) if np.linalg.norm(goal[:2] - self._pos[:2]) > 0.03 else goal[2]
            self._close = 0.0
            turned = self._turn(self._object_grasp_yaw(sim, step.obj, ctx), dt)
            reached = self._move(goal, self.speed, dt) and turned
        elif phase == "descend":
            goal = np.array([*(self._grasp_xy(sim, step.obj) + ctx["grasp_off"]), self._grasp_z(sim, step.obj)])
            self._turn(self._object_grasp_yaw(sim, step.obj, ctx), dt)
            reached = self._move(goal, self.slow_speed, dt, tol=0.002)
        elif phase in ("close", "open"):
            self._close = 1.0 if phase == "close" else 0.0
            self._timer += dt
            reached = self._timer >= ctx[f"{phase}_wait"]
        elif phase == "lift":
            goal = np.array([*self._pos[:2], self._carry_z(sim, step)])
            reached = self._move(goal, self.slow_speed, dt)
        elif phase == "carry":
            held_off = self._grasp_xy(sim, step.obj) - sim.object_pos(step.obj)[:2]  # 0 unless a grasp point
            rec = sim.object_pos(step.receptacle)[:2] + held_off
            goal = np.array([*(rec + ctx["place_off"]), self._carry_z(sim, step)])
            reached = self._move(goal, self.speed, dt)
        elif phase == "lower":
            goal = np.array([*self._pos[:2], self._place_z(sim, step)])
            reached = self._move(goal, self.slow_speed, dt, tol=0.002)
        elif phase == "retreat":
            goal = np.array([*self._pos[:2], self._place_z(sim, step) + APPROACH_HEIGHT])
            reached = self._move(goal, self.slow_speed, dt)
        elif phase == "home":
            goal = np.asarray(sim.spec.home, float)
            reached = self._move(goal, self.speed, dt, tol=0.01)
        if reached:
            self._i += 1
            self._timer = 0.0
