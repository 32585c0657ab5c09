"""Scenes: the simulation resets itself to a case and judges success; on hardware a person arranges
the case (the env asks) and success is not known to the env."""
import pytest

from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env import make_env
from diffusion_framework.env.scene import OperatorScene, SimScene
from helpers_env import compose_collect, make_fake_env, ramp, run_chunk


def test_the_simulated_scene_needs_a_case_and_judges_success():
    cfg = compose_collect(["operator=t", "env.render=false"])
    with make_env(cfg.env, cfg.task) as env:
        assert isinstance(env.scene, SimScene) and env.scene.simulated and env.scene.prompt(1) is None
        with pytest.raises(ValueError, match="needs a case index"):
            env.reset()
        env.reset(case=1, seed=0)
        assert env.is_success() is False


def test_the_operator_scene_asks_for_the_case_and_leaves_success_unknown():
    rb = ReplayBuffer.in_memory()
    env, _, _ = make_fake_env(replay_buffer=rb)
    assert isinstance(env.scene, OperatorScene) and not env.scene.simulated
    assert env.scene.prompt(3) == "arrange case 3"
    env.reset(case=3)
    assert env.is_success() is None
    env.start_episode({"operator": "alice"})
    run_chunk(env, *ramp(env, 2))
    env.end_episode(save=True)  # nobody said: saved as not successful
    assert rb.episode_meta(0)["success"] is False and rb.episode_meta(0)["case"] == 3


def test_a_scripted_teleop_is_refused_without_a_simulated_scene():
    from diffusion_framework.env import make_teleop

    env, _, _ = make_fake_env()
    with pytest.raises(ValueError, match="teleop=scripted needs the simulation"):
        make_teleop(compose_collect(["operator=t", "teleop=scripted"]).teleop, env)


def test_task_facts_come_from_the_task_config_with_no_fallback_to_drift_from():
    from omegaconf import OmegaConf

    cfg = compose_collect(["operator=t", "env.render=false"])
    with make_env(cfg.env, cfg.task) as env:
        assert (env.task.n_cases, env.task.time_limit_s) == (cfg.task.n_cases, cfg.task.time_limit_s) == (10, 25)
        assert (env.scene.world.task.n_cases, env.scene.world.task.time_limit_s) == (10, 25)  # the sim twin's too
    task = OmegaConf.to_container(cfg.task, resolve=True)
    del task["time_limit_s"]
    with pytest.raises(KeyError, match=r"task config 'pick_place': missing key 'time_limit_s'"):
        make_env(cfg.env, task)
