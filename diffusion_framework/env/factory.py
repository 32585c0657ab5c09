"""Build a RobotEnv, its simulated world and its teleoperator from the composed Hydra configs.

`env=sim|real` names a typed config (`diffusion_framework.env.config`) whose `_target_` is one of the
two builders below; Hydra hands them the robot, camera rig, safety limits, latencies and homing as
their dataclasses (or, for a hardware robot, the adapter its `_target_` names). Teleops are built the
same way, with the env's parts they need passed in.
"""
from __future__ import annotations

from typing import Any, Mapping

from hydra.utils import get_class, instantiate

from diffusion_framework.common.clock import SimClock, WallClock
from diffusion_framework.env.cameras.rigs import OpenCVCameraRig, RealSenseCameraRig, SimCameraRig
from diffusion_framework.env.config import EnvSettings
from diffusion_framework.env.env import RobotEnv, TaskInfo
from diffusion_framework.env.robots.base import Robot
from diffusion_framework.env.robots.sim_robot import SimArmConfig
from diffusion_framework.env.scene import OperatorScene, SimScene
from diffusion_framework.env.teleop.base import Teleop

HARDWARE_RIGS = (OpenCVCameraRig, RealSenseCameraRig)


def _plain(cfg) -> dict:
    """OmegaConf node or mapping -> plain dict (resolved)."""
    from omegaconf import OmegaConf  # noqa: PLC0415

    return OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)


def _require(cfg: Mapping, key: str, where: str) -> Any:
    if key not in cfg:
        raise KeyError(f"{where}: missing key {key!r} (have {sorted(cfg)})")
    return cfg[key]


def task_info(cfg_task) -> TaskInfo:
    """The task facts collection and evaluation use, from the task config's own values (no fallbacks)."""
    task = _plain(cfg_task)
    name = _require(task, "name", "task config")
    where = f"task config {name!r}"
    info = TaskInfo(name=name, n_cases=int(_require(task, "n_cases", where)),
                    time_limit_s=float(_require(task, "time_limit_s", where)),
                    image_size=tuple(int(v) for v in _require(task, "image_size", where)),
                    dataset_path=task.get("dataset_path"))
    if info.n_cases < 1 or not info.time_limit_s > 0:
        raise ValueError(f"{where}: need n_cases >= 1 and time_limit_s > 0, got {info.n_cases}, {info.time_limit_s}")
    return info


def make_sim_task(cfg_task):
    """The simulated twin of a task config: its `sim` block names it and sets its layout knobs."""
    from diffusion_framework.sim.tasks import make_task  # noqa: PLC0415 - sim only

    info, task = task_info(cfg_task), _plain(cfg_task)
    sim = dict(_require(task, "sim", f"task config {info.name!r}"))
    return make_task(_require(sim, "task", f"task config {info.name!r} (sim)"), n_cases=info.n_cases,
                     time_limit_s=info.time_limit_s, **{k: v for k, v in sim.items() if k != "task"})


def make_world(cfg_task, render: bool = True, arm: SimArmConfig | None = None, rig: SimCameraRig | None = None):
    """The simulated world of a task config, with the arm's physics and the rig's global camera."""
    from diffusion_framework.sim.world import SimWorld  # noqa: PLC0415 - sim only

    arm, rig = arm or SimArmConfig(), rig or SimCameraRig()
    return SimWorld(make_sim_task(cfg_task), image_size=task_info(cfg_task).image_size, render=render,
                    timestep=arm.physics_timestep, global_camera=rig.global_camera)


def make_env(cfg_env, cfg_task, replay_buffer_path: str | None = None) -> RobotEnv:
    """RobotEnv for `env=<sim|real>` and `task=<name>`; `replay_buffer_path` is where saved episodes go."""
    task = task_info(cfg_task)  # before anything is built: a bad task config leaks nothing
    if "_target_" not in cfg_env:
        raise ValueError(f"env config: no _target_ (compose it from conf/env/, e.g. env=sim); got keys {sorted(cfg_env)}")
    build = instantiate(cfg_env, _convert_="object", _partial_=True)  # the run-time parts are passed as they are
    return build(task=task, task_config=cfg_task, replay_buffer=replay_buffer_path)


def _expect(value, kind, key: str, expected: str):
    if not isinstance(value, kind):
        raise ValueError(f"{key}: expected {expected}, got {value!r}")
    return value


def build_sim_env(*, task: TaskInfo, task_config, robot: SimArmConfig, cameras: SimCameraRig, render: bool,
                  replay_buffer=None, **settings) -> RobotEnv:
    """env=sim: the task's MuJoCo world, its arm and (unless `render` is false) its two cameras."""
    from diffusion_framework.env.robots.sim_robot import SimRobot  # noqa: PLC0415

    arm = _expect(robot, SimArmConfig, "env.robot", "the simulated arm (robot=sim)")
    rig = _expect(cameras, SimCameraRig, "env.cameras", "a simulated camera rig (camera=sim, sim_side)")
    settings = EnvSettings(**settings)
    scene = SimScene(make_world(task_config, render, arm, rig))
    sim = scene.world.sim
    sim_robot = SimRobot(sim, arm.gripper_pwm, command_latency_s=settings.latency.robot_action_s,
                         state_latency_s=settings.latency.robot_obs_s, gripper_state=arm.gripper_state)
    return RobotEnv(sim_robot, rig.open(sim) if render else {}, SimClock(lambda: sim.time, sim_robot.step_until),
                    settings=settings, scene=scene, task=task, replay_buffer=replay_buffer, camera_setup=rig.setup)


def build_real_env(*, task: TaskInfo, task_config, robot: Robot, cameras, replay_buffer=None, **settings) -> RobotEnv:
    """env=real: a Robot adapter and a camera rig on the wall clock, the env's control thread sending
    actions at their times; a person arranges each case."""
    _expect(robot, Robot, "env.robot", "a Robot adapter (env.robot._target_: the class of your arm's adapter)")
    rig = _expect(cameras, HARDWARE_RIGS, "env.cameras", "a hardware camera rig (camera=opencv, realsense)")
    clock = WallClock()
    return RobotEnv(robot, rig.open(task.image_size, clock), clock, settings=EnvSettings(**settings),
                    scene=OperatorScene(), task=task, replay_buffer=replay_buffer, camera_setup=rig.setup,
                    control_thread=True)


def make_teleop(cfg_teleop, env: RobotEnv) -> Teleop:
    """The teleop `cfg_teleop._target_` names, given the env's gripper range and control period (and,
    for the scripted expert, the simulated world it reads)."""
    deps = {"pwm": env.robot.pwm, "control_period": env.control_period}
    if get_class(_require(cfg_teleop, "_target_", "teleop config")).reads_sim_world:
        if not isinstance(env.scene, SimScene):
            raise ValueError("teleop=scripted needs the simulation (env=sim): the expert reads true object poses")
        deps["world"] = env.scene.world
    return instantiate(cfg_teleop, _convert_="object", _partial_=True)(**deps)
