"""Typed configs: every component is composed onto its schema, whose defaults are their only copy;
misspelt keys and wrong types fail when the config is composed, values when it is built."""
import inspect
import os
import re
import shutil
from dataclasses import MISSING, fields, is_dataclass

import pytest
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from diffusion_framework.common.paths import CONF_DIR
from diffusion_framework.configs import SCHEMAS, compose_config
from diffusion_framework.env import make_env, make_teleop
from diffusion_framework.env.cameras.rigs import OpenCVCameraRig, SimCameraRig
from diffusion_framework.env.teleop.keyboard import KeyboardTeleop
from diffusion_framework.env.task_config import PaperFacts, SimTaskConfig, TaskConfig
from diffusion_framework.eval.ballot import SimBallot, make_ballot
from diffusion_framework.model.encoders import FPNEncoderConfig, ObsEncoder, ResNetEncoderConfig
from diffusion_framework.model.transformer import TransformerDenoiser, TransformerDenoiserConfig
from diffusion_framework.model.unet1d import ConditionalUnet1D, ConditionalUnet1DConfig
from diffusion_framework.policy.config import DiffusionPolicyConfig
from diffusion_framework.policy.diffusion_policy import DiffusionPolicy
from diffusion_framework.policy.parts import PASSED_BY_POLICY
from helpers_env import compose_collect


def _schema_defaults(schema) -> dict:
    """{dotted key: default} of a schema's leaves, nested dataclasses expanded."""
    out = {}
    for f in fields(schema):
        if f.default is not MISSING:
            value = f.default
        elif f.default_factory is not MISSING:
            value = f.default_factory()
        else:
            continue
        if is_dataclass(value):
            out.update({f"{f.name}.{k}": v for k, v in _schema_defaults(type(value)).items()})
        else:
            out[f.name] = value
    return out


def _leaves(node: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in node.items():
        if isinstance(value, dict) and value and key != "latency_s":
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


@pytest.mark.parametrize("group, name", [(g, n) for g, names in SCHEMAS.items() for n in names
                                          if g not in ("eval", "train", "main", "task")
                                          and (g, n) != ("optimizer", "adamw")])
def test_no_yaml_restates_a_default_its_schema_holds(group, name):
    """Each default lives in its schema only: a group's yaml sets only what differs from it (train.yaml's
    blocks and the main configs: test_the_main_configs_take_their_settings_from_schemas_and_restate_no_default;
    the tasks: test_every_task_yaml_starts_from_the_task_schema_and_restates_none_of_its_defaults)."""
    raw = OmegaConf.to_container(OmegaConf.load(f"{CONF_DIR}/{group}/{name}.yaml"))
    assert f"/schema/{group}/{name}@_here_" in raw.pop("defaults")
    defaults = _schema_defaults(SCHEMAS[group][name])
    restated = {k: v for k, v in _leaves(raw).items() if k in defaults and OmegaConf.create({"v": v}).v == defaults[k]}
    assert restated == {}, f"conf/{group}/{name}.yaml restates its schema's defaults {restated}"


TASKS = sorted(f[:-5] for f in os.listdir(f"{CONF_DIR}/task") if f.endswith(".yaml"))


@pytest.mark.parametrize("task", TASKS)
def test_every_task_yaml_starts_from_the_task_schema_and_restates_none_of_its_defaults(task):
    raw = OmegaConf.to_container(OmegaConf.load(f"{CONF_DIR}/task/{task}.yaml"))
    assert "/schema/task/base@_here_" in raw.pop("defaults")
    defaults = {**_schema_defaults(TaskConfig), **{f"sim.{k}": v for k, v in _schema_defaults(SimTaskConfig).items()}}
    restated = {k: v for k, v in _leaves(raw).items() if k in defaults and OmegaConf.create({"v": v}).v == defaults[k]}
    assert restated == {}, f"conf/task/{task}.yaml restates its schema's defaults {restated}"
    # what the studies and multi-task training read from the yaml itself (no schema merged) stays in it
    assert {"name", "dataset_path", "shape_meta", "n_cases", "time_limit_s"} <= set(raw) and raw["name"] == task
    cfg = compose_config("train", [f"task={task}"])
    assert OmegaConf.get_type(cfg.task) is TaskConfig and OmegaConf.get_type(cfg.task.sim) is SimTaskConfig
    assert OmegaConf.get_type(cfg.task.paper) is PaperFacts and cfg.task.sim.task == task


@pytest.mark.parametrize("schema, cls, passed", [
    (ResNetEncoderConfig, ObsEncoder, PASSED_BY_POLICY["encoder"]),
    (FPNEncoderConfig, ObsEncoder, PASSED_BY_POLICY["encoder"]),
    (ConditionalUnet1DConfig, ConditionalUnet1D, PASSED_BY_POLICY["denoiser"]),
    (TransformerDenoiserConfig, TransformerDenoiser, PASSED_BY_POLICY["denoiser"]),
    (DiffusionPolicyConfig, DiffusionPolicy, set()),
])
def test_the_policy_part_schemas_are_their_constructors_arguments_with_the_same_defaults(schema, cls, passed):
    """A composed policy config names only arguments its class takes (make_policy refuses others), and a
    policy file written before a key existed (its constructor default fills it in) builds the same policy."""
    params = {n: p for n, p in inspect.signature(cls.__init__).parameters.items() if n != "self" and n not in passed}
    keys = [f.name for f in fields(schema) if f.name not in ("_target_", "_partial_")]
    assert set(keys) <= set(params), f"{schema.__name__} declares {sorted(set(keys) - set(params))}"
    for key, value in _schema_defaults(schema).items():
        name = key.split(".")[0]
        if name in params and params[name].default is not inspect.Parameter.empty and key != "backbone":
            default = params[name].default
            assert (list(default) if isinstance(default, tuple) else default) == value, key


def test_eval_real_takes_its_policy_and_rollout_blocks_from_their_schemas():
    raw = OmegaConf.load(f"{CONF_DIR}/eval_real.yaml")
    assert "policy" not in raw and "rollout" not in raw
    cfg = compose_config("eval_real", ["run_dir=x", "rollout.inference_s=measured", "policy.scheduler=unipc"])
    assert cfg.rollout.latency_s == 0.0 and cfg.rollout.inference_s == "measured" and cfg.policy.scheduler == "unipc"
    with pytest.raises(ConfigCompositionException, match="rollout.time_limt_s"):
        compose_config("eval_real", ["run_dir=x", "rollout.time_limt_s=3"])


def test_the_optimizer_recipes_set_what_the_schema_leaves_open_and_build_adamw():
    from diffusion_framework.model.optimizer import AdamWRecipe

    for denoiser in ("unet", "transformer"):
        cfg = compose_config("train", [f"denoiser={denoiser}"])
        raw = OmegaConf.load(f"{CONF_DIR}/optimizer/{denoiser}.yaml")
        assert {"betas", "denoiser_weight_decay", "lr_warmup_steps"} <= set(raw) and "lr" not in raw
        recipe = instantiate(cfg.optimizer)
        assert isinstance(recipe, AdamWRecipe) and recipe.lr == 1.0e-4 and recipe.betas == tuple(cfg.optimizer.betas)


@pytest.mark.parametrize("override, message", [
    ("env.safety.max_translaton_per_step=0.1", "Could not override 'env.safety.max_translaton_per_step'"),
    ("teleop.noise_stdm=0.02", "Could not override 'teleop.noise_stdm'"),
    ("env.control_hz=fast", "env.control_hz=fast"),
    ("env.render=maybe", "env.render=maybe"),
])
def test_a_misspelt_key_or_a_wrong_type_on_the_command_line_fails_naming_it(override, message):
    with pytest.raises(ConfigCompositionException, match=message.replace(".", r"\.").replace("(", r"\(")):
        compose_collect(["operator=t", override])


def test_a_misspelt_key_in_a_users_yaml_fails_naming_the_key_and_the_schema(tmp_path):
    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf)
    (conf / "camera" / "lab_rig.yaml").write_text(
        "defaults:\n  - /schema/camera/opencv@_here_\n  - _self_\nsetup: lab\nsourcs: {camera_0: 4, camera_1: 6}\n")
    with pytest.raises(ConfigCompositionException) as err:
        compose_config("collect", ["operator=t", "env=real", "camera@env.cameras=lab_rig"], config_dir=str(conf))
    text = str(err.value) + str(err.value.__cause__)
    assert "sourcs" in text and "OpenCVCameraRig" in text


def test_values_are_checked_where_they_are_declared():
    for override, message in [("env.latency.robot_action_s=-0.1", "env.latency: delays must be >= 0"),
                              ("env.control_hz=0", "need control_hz > 0"),
                              ("env.robot.physics_timestep=0", "physics_timestep must be > 0"),
                              ("env.cameras.latency_s.camera_1=-1", "latency_s must be >= 0"),
                              ("env.robot.gripper_pwm.open_us=2000", "open_us and closed_us must differ")]:
        cfg = compose_collect(["operator=t", "env.render=false", override])
        with pytest.raises(Exception, match=message):
            make_env(cfg.env, cfg.task)


def test_the_composed_env_carries_every_default_and_builds_the_typed_parts():
    cfg = compose_collect(["operator=t", "env.render=false"])
    assert OmegaConf.get_type(cfg.env.cameras) is SimCameraRig and cfg.env.safety.max_nonfinite_per_episode == 10
    with make_env(cfg.env, cfg.task) as env:
        assert env.settings.safety.max_translation_per_step == 0.05 and env.control_period == pytest.approx(0.1)
        assert env.robot.pwm.closed_us == 2000.0 and env.cameras == {}


def test_a_hardware_robot_is_built_from_its_target_and_unknown_arguments_are_refused(tmp_path):
    video = str(tmp_path / "none.avi")
    real = ["operator=t", "env=real", "env.robot._target_=helpers_env.WallFakeArm", "camera@env.cameras=opencv",
            f"env.cameras.sources.camera_0={video}", f"env.cameras.sources.camera_1={video}"]
    cfg = compose_collect(real)
    assert OmegaConf.get_type(cfg.env.cameras) is OpenCVCameraRig and cfg.env.latency.robot_action_s == 0.1
    with pytest.raises(Exception, match="unexpected keyword argument 'host'"):
        make_env(compose_collect([*real, "+env.robot.host=10.0.0.2"]).env, cfg.task)
    with pytest.raises(ValueError, match="env.robot: expected a Robot adapter"):
        make_env(compose_collect([*real, "env.robot._target_=collections.OrderedDict"]).env, cfg.task)


def test_teleops_and_ballots_are_built_from_their_targets():
    cfg = compose_collect(["operator=t", "env.render=false", "teleop=keyboard", "teleop.step_m=0.02"])
    with make_env(cfg.env, cfg.task) as env:
        teleop = make_teleop(cfg.teleop, env)
    assert isinstance(teleop, KeyboardTeleop) and teleop.step_m == 0.02 and teleop.realtime and not teleop.discard_failed
    panel = ["ann", "bob"]
    ballot = make_ballot(compose_config("eval_real", ["run_dir=x", "+ballot.error_rates.bob=0.5"]).ballot, panel)
    assert isinstance(ballot, SimBallot) and ballot.error_rates == {"ann": 0.05, "bob": 0.5}
    with pytest.raises(ValueError, match="unknown evaluators"):
        make_ballot(compose_config("eval_real", ["run_dir=x", "+ballot.error_rates.zed=0.5"]).ballot, panel)


# ---- nonsense settings are refused when the config is composed, by key and with the expected range ----------
REQUIRED = {"train": [], "collect": ["operator=t"], "eval_real": ["run_dir=x"]}


@pytest.mark.parametrize("name, override, message", [
    ("train", "training.grad_clip_norm=nan", "training.grad_clip_norm=nan: expected null or a finite number > 0"),
    ("train", "training.grad_clip_norm=-1", "training.grad_clip_norm=-1.0: expected null or a finite number > 0"),
    ("train", "ema.power=nan", "ema.power=nan: expected a finite number > 0"),
    ("train", "ema.max_value=1.5", "ema.max_value=1.5: expected a number in [min_value, 1]"),
    ("train", "training.num_epochs=0.5", "training.num_epochs=0.5"),  # a whole number: a type error by key
    ("train", "training.num_epochs=inf", "training.num_epochs=inf"),
    ("train", "training.max_steps=0.5", "training.max_steps=0.5"),
    ("train", "training.stop_after_epoch=-1", "training.stop_after_epoch=-1: expected null or a whole number >= 1"),
    ("train", "training.val_every=0", "training.val_every=0: expected a whole number >= 1"),
    ("train", "training.checkpoint_steps=[10,0]", "training.checkpoint_steps=[10, 0]: expected gradient steps >= 1"),
    ("train", "dataset.val_ratio=1.0", "dataset.val_ratio=1.0: expected a fraction in [0, 1)"),
    ("train", "val_dataloader.batch_size=0", "val_dataloader.batch_size=0: expected a whole number >= 1"),
    ("collect", "n_episodes=nan", "n_episodes=nan"),
    ("collect", "n_episodes=1.5", "n_episodes=1.5"),
    ("collect", "max_attempts=0", "max_attempts=0: expected null or a whole number >= 1"),
    ("collect", "start_case=-1", "start_case=-1: expected a whole number >= 0"),
    ("collect", "seed=-1", "seed=-1: expected a whole number >= 0"),
    ("eval_real", "n_trials=0", "n_trials=0: expected a whole number >= 1"),
    ("eval_real", "heldout_trials=-1", "heldout_trials=-1: expected a whole number >= 0"),
    ("eval_real", "workers=0", "workers=0: expected a whole number >= 1"),
])
def test_a_nonsense_setting_is_refused_when_composed_naming_the_key_and_the_range(name, override, message):
    with pytest.raises(ConfigCompositionException, match=re.escape(message)):
        compose_config(name, [*REQUIRED[name], override])


@pytest.mark.parametrize("name, key, schema", [
    ("train", "training", ("train", "training")), ("train", "ema", ("train", "ema")),
    ("train", "dataset", ("train", "dataset")), ("train", "dataloader", ("train", "dataloader")),
    ("train", "val_dataloader", ("train", "val_dataloader")),
    ("train", "_here_", ("main", "train")), ("collect", "_here_", ("main", "collect")),
    ("eval_real", "_here_", ("main", "eval_real")),
])
def test_the_main_configs_take_their_settings_from_schemas_and_restate_no_default(name, key, schema):
    group, schema_name = schema
    raw = OmegaConf.to_container(OmegaConf.load(f"{CONF_DIR}/{name}.yaml"))
    assert f"/schema/{group}/{schema_name}@{key}" in raw.pop("defaults")
    block = raw if key == "_here_" else raw.get(key, {})
    defaults = _schema_defaults(SCHEMAS[group][schema_name])
    restated = {k: v for k, v in _leaves(block).items() if k in defaults and OmegaConf.create({"v": v}).v == defaults[k]}
    assert restated == {}, f"conf/{name}.yaml restates the defaults {restated} of {SCHEMAS[group][schema_name]}"
    cfg = compose_config(name, REQUIRED[name])
    node = cfg if key == "_here_" else cfg[key]
    assert OmegaConf.get_type(node) is SCHEMAS[group][schema_name]


def test_the_settings_keep_their_defaults():
    train = compose_config("train")
    assert (train.training.num_epochs, train.training.grad_clip_norm, train.training.val_every) == (600, 1.0, 1)
    assert (train.ema.power, train.ema.max_value, train.dataset.val_ratio) == (0.75, 0.9999, 0.05)
    assert (train.dataloader.num_workers, train.val_dataloader.num_workers, train.dataloader.pin_memory) == (4, 2, True)
    assert (train.n_obs_steps, train.horizon, train.n_action_steps, train.seed, train.logging.mode) == (2, 16, 8, 42,
                                                                                                        "offline")
    assert (train.policy.horizon, train.policy.image_size, train.policy.encoder) == (16, [96, 96], train.encoder)
    assert (train.policy.noise_scheduler.num_train_timesteps, train.policy.inference_scheduler) == (100, "ddim")
    assert (train.encoder.backbone, train.encoder.crop_ratio, train.encoder.stages, train.denoiser.n_layers) == (
        "resnet18", 0.875, 4, 8)
    assert (train.task.sim.case_seed, train.task.sim.jitter_m, train.task.sim.jitter_yaw) == (0, 0.01, 0.15)
    unet_fpn = compose_config("train", ["denoiser=unet", "encoder=fpn_resnet34"])
    assert list(unet_fpn.denoiser.down_dims) == [256, 512, 1024] and unet_fpn.encoder.fpn_channels == 128
    collect_cfg = compose_config("collect", ["operator=t"])
    assert (collect_cfg.n_episodes, collect_cfg.max_attempts, collect_cfg.dataset_path) == (10, None,
                                                                                            collect_cfg.task.dataset_path)
    eval_cfg = compose_config("eval_real", ["run_dir=x"])
    assert (eval_cfg.n_trials, eval_cfg.eval_dir, eval_cfg.workers, eval_cfg.stop_key) == (5, "x/eval", 1, "s")
