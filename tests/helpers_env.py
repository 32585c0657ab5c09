"""Shared helpers for the env/sim tests: config composition and small fakes for hardware."""
from __future__ import annotations

import time

import numpy as np

from diffusion_framework.common.clock import SimClock, WallClock
from diffusion_framework.configs import compose_config
from diffusion_framework.env import RobotEnv, TaskInfo
from diffusion_framework.env.config import EnvSettings
from diffusion_framework.env.robots.base import GripperPWM, Robot, RobotState, finite_command

def compose_collect(overrides: list[str]):
    """The collect.py config as a user would compose it from the command line."""
    return compose_config("collect", overrides)


def task_config(name: str = "pick_place", *overrides: str):
    """conf/task/<name>.yaml with `overrides` (e.g. "task.image_size=[32,40]"), as collect.py composes it."""
    return compose_collect(["operator=t", f"task={name}", *overrides]).task


def sim_world(name: str = "pick_place", *overrides: str, render: bool = False):
    """The simulated world env=sim builds for task `name` (state-only unless `render`)."""
    from diffusion_framework.env.factory import make_world  # noqa: PLC0415

    return make_world(task_config(name, *overrides), render=render)


class ManualTime:
    """A clock the test moves by hand (stands in for the simulation behind SimClock)."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def now(self) -> float:
        return self.t

    def advance_to(self, t: float) -> None:
        self.t = t


class WallTime:
    """Unix time, for a FakeArm driven by the env's control thread on the wall clock."""

    def now(self) -> float:
        return time.time()


class FakeArm(Robot):
    """A hardware stand-in: reaches each commanded target at its time, records every call."""

    def __init__(self, time: ManualTime, pose=(0.0, 0.0, 0.2, 0.0, 0.0, 0.0), fail_on_command: bool = False):
        self.time = time
        self.pose = np.asarray(pose, float)
        self.pwm = GripperPWM()
        self.gripper = 1000.0
        self.commands: list[tuple[np.ndarray, float, float]] = []  # (target, pwm, at_time)
        self.sent_at: list[float] = []  # when each command arrived
        self.stops = 0
        self.fail_on_command = fail_on_command

    def connect(self) -> None:
        pass

    def get_state(self) -> RobotState:
        return RobotState(self.time.now(), self.pose.copy(), self.gripper)

    def command(self, target_pose, gripper_pwm, at_time) -> None:
        if self.fail_on_command:
            raise ConnectionError("robot cable unplugged")
        target_pose, gripper_pwm = finite_command(target_pose, gripper_pwm)
        self.commands.append((target_pose.copy(), gripper_pwm, float(at_time)))
        self.sent_at.append(self.time.now())
        self.pose, self.gripper = target_pose.copy(), gripper_pwm

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        pass


class WallFakeArm(FakeArm):
    """A FakeArm on unix time that Hydra can build (`env.robot._target_=helpers_env.WallFakeArm`)."""

    def __init__(self):
        super().__init__(WallTime())


def make_fake_env(cameras=None, wall: bool = False, **kw):
    """A RobotEnv over a FakeArm on hand-moved time, or (`wall`) on the wall clock with the env's
    control thread as on hardware; `cameras(time)` builds its cameras."""
    t = WallTime() if wall else ManualTime()
    arm = FakeArm(t, **{k: kw.pop(k) for k in ("fail_on_command", "pose") if k in kw})
    cams = cameras(t) if cameras else {}
    clock = WallClock() if wall else SimClock(t.now, t.advance_to)
    settings = EnvSettings(**{k: kw.pop(k) for k in ("action_horizon_s", "latency", "safety", "home") if k in kw})
    env = RobotEnv(arm, cams, clock, settings=settings, task=TaskInfo("fake", 3, 5.0, (4, 5)), control_thread=wall, **kw)
    return env, arm, t


def run_chunk(env, actions, timestamps, perturbations=None) -> dict[str, int]:
    """Hand `actions` over as one chunk and let time run until the last kept one is due (one control period
    when none was kept); what became of the actions meanwhile, counted."""
    before = env.stats.counts.as_dict()
    now = env.clock.now()
    submitted = env.submit_actions(actions, timestamps, perturbations)
    kept = submitted.kept
    env.run_until(float(np.asarray(timestamps, np.float64)[kept[-1]]) if len(kept) else now + env.control_period)
    return {k: v - before[k] for k, v in env.stats.counts.as_dict().items()}


def ramp(env, n, step=0.01):
    """n actions moving +x by `step` each, timestamped on the next n control ticks."""
    now = env.clock.now()
    acts = np.tile(np.r_[env.robot_state().eef_pose, 1500.0], (n, 1))
    acts[:, 0] += step * np.arange(1, n + 1)
    return acts, now + env.control_period * np.arange(1, n + 1)
