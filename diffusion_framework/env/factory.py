"""Build a RobotEnv (and the matching teleoperator) from the Hydra config groups env/ robot/ camera/ task/."""
from __future__ import annotations

from typing import Any, Mapping

from diffusion_framework.common.clock import SimClock, WallClock
from diffusion_framework.data.contract import CAMERA_KEYS
from diffusion_framework.env.cameras.base import Camera
from diffusion_framework.env.env import RobotEnv, TaskInfo
from diffusion_framework.env.homing import HomeConfig
from diffusion_framework.env.robots.base import GripperPWM
from diffusion_framework.env.safety import SafetyLimits
from diffusion_framework.env.scene import OperatorScene, SimScene
from diffusion_framework.env.teleop.base import Teleop


def _plain(cfg) -> dict:
    """OmegaConf node or mapping -> plain dict (resolved)."""
    try:
        from omegaconf import OmegaConf  # noqa: PLC0415

        if OmegaConf.is_config(cfg):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        pass
    return dict(cfg)


def _require(cfg: Mapping, key: str, where: str) -> Any:
    if key not in cfg:
        raise KeyError(f"{where}: missing key {key!r} (have {sorted(cfg)})")
    return cfg[key]


def _task_info(task: dict) -> TaskInfo:
    """The task facts the env needs, from the task config's own values (no fallbacks to drift from them)."""
    name = _require(task, "name", "task config")
    sim = _require(task, "sim", f"task config {name!r}")
    return TaskInfo(name=name, n_cases=int(_require(sim, "n_cases", f"task config {name!r} (sim)")),
                    time_limit_s=float(_require(sim, "time_limit_s", f"task config {name!r} (sim)")),
                    dataset_path=task.get("dataset_path"))


def make_world(cfg_env, cfg_task):
    """The simulated task world for (env, task) configs; state-only when `env.render` is false."""
    from diffusion_framework.sim.world import make_world as _make_world  # noqa: PLC0415 - sim only

    env, task = _plain(cfg_env), _plain(cfg_task)
    sim = dict(_require(task, "sim", f"task config {task.get('name')!r}"))
    cams = env.get("cameras", {})
    name = sim.pop("task")
    return _make_world(name, render=bool(env.get("render", True)), image_size=tuple(task["image_size"]),
                       timestep=float(_require(_require(env, "robot", "env config"), "physics_timestep",
                                               "env config (robot)")),
                       global_camera=cams.get("global_camera"), **sim)


def _make_cameras(cams: dict, image_size, clock, sim=None) -> dict[str, Camera]:
    kind = _require(cams, "type", "camera config")
    latency = cams.get("latency_s", {})
    if kind == "sim":
        from diffusion_framework.env.cameras.sim_camera import SimCamera  # noqa: PLC0415

        return {} if not sim.can_render else {k: SimCamera(sim, k, latency.get(k, 0.0)) for k in CAMERA_KEYS}
    if kind == "opencv":
        from diffusion_framework.env.cameras.opencv_camera import OpenCVCamera  # noqa: PLC0415

        sources = _require(cams, "sources", "camera config (opencv)")
        return {k: OpenCVCamera(sources[k], image_size, latency.get(k, 0.0), clock) for k in CAMERA_KEYS}
    if kind == "realsense":
        from diffusion_framework.env.cameras.realsense_camera import RealSenseCamera  # noqa: PLC0415

        serials = _require(cams, "serials", "camera config (realsense)")
        return {k: RealSenseCamera(serials[k], image_size, latency_s=latency.get(k, 0.0), clock=clock)
                for k in CAMERA_KEYS}
    raise ValueError(f"camera config: unknown type {kind!r}; expected sim, opencv or realsense")


def make_env(cfg_env, cfg_task, replay_buffer_path: str | None = None) -> RobotEnv:
    """RobotEnv for `env=<sim|...>` and `task=<name>`; `replay_buffer_path` is where saved episodes go."""
    env, task = _plain(cfg_env), _plain(cfg_task)
    task_info = _task_info(task)  # before anything is built: a bad task config leaks nothing
    robot_cfg = _require(env, "robot", "env config")
    cams_cfg = _require(env, "cameras", "env config")
    pwm = GripperPWM(**robot_cfg.get("gripper_pwm", {}))
    latency = env.get("latency", {})
    sim = None
    if robot_cfg.get("type") == "sim":
        from diffusion_framework.env.robots.sim_robot import SimRobot  # noqa: PLC0415

        scene = SimScene(make_world(cfg_env, cfg_task))
        sim = scene.world.sim
        robot = SimRobot(sim, pwm, command_latency_s=float(latency.get("robot_action_s", 0.0)),
                         state_latency_s=float(latency.get("robot_obs_s", 0.0)))
        clock = SimClock(lambda: sim.time, robot.step_until)
    elif "_target_" in robot_cfg:  # a hardware adapter: any Robot subclass, built by Hydra
        from hydra.utils import instantiate  # noqa: PLC0415

        robot = instantiate({k: v for k, v in robot_cfg.items() if k != "type"})
        clock, scene = WallClock(), OperatorScene()
    else:
        raise ValueError(f"robot config: type {robot_cfg.get('type')!r} is not 'sim' and has no _target_ "
                         "(the class of your Robot adapter)")
    cameras = _make_cameras(cams_cfg, tuple(task["image_size"]), clock, sim)
    return RobotEnv(robot, cameras, clock, control_hz=float(env.get("control_hz", 10)),
                    n_obs_steps=int(env.get("n_obs_steps", 2)),
                    action_horizon_s=float(env.get("action_horizon_s", 2.0)),
                    robot_action_latency_s=float(latency.get("robot_action_s", 0.0)),
                    robot_obs_latency_s=float(latency.get("robot_obs_s", 0.0)),
                    safety=SafetyLimits(**env.get("safety", {})), scene=scene, task=task_info,
                    replay_buffer=replay_buffer_path, camera_setup=str(cams_cfg.get("setup", "default")),
                    seed=int(env.get("seed", 0)), home=HomeConfig(**env.get("home", {})),
                    control_thread=isinstance(clock, WallClock))


def make_teleop(cfg_teleop, env: RobotEnv) -> Teleop:
    teleop = _plain(cfg_teleop)
    kind = _require(teleop, "type", "teleop config")
    if kind == "scripted":
        from diffusion_framework.env.teleop.scripted import ScriptedTeleop  # noqa: PLC0415

        if not isinstance(env.scene, SimScene):
            raise ValueError("teleop=scripted needs the simulation (env=sim): the expert reads true object poses")
        return ScriptedTeleop(env.scene.world, env.robot.pwm, env.control_period, seed=int(teleop.get("seed", 0)),
                              noise_std_m=float(teleop.get("noise_std_m", 0.0)),
                              noise_time_s=float(teleop.get("noise_time_s", 0.8)),
                              return_home=bool(teleop.get("return_home", True)))
    if kind == "keyboard":
        from diffusion_framework.env.teleop.keyboard import KeyboardTeleop  # noqa: PLC0415

        return KeyboardTeleop(env.robot.pwm, step_m=float(teleop.get("step_m", 0.01)),
                              step_rad=float(teleop.get("step_rad", 0.05)))
    raise ValueError(f"teleop config: unknown type {kind!r}; expected scripted or keyboard")
