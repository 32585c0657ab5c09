"""Typed configs: every component is composed onto its schema, whose defaults are their only copy;
misspelt keys and wrong types fail when the config is composed, values when it is built."""
import shutil
from dataclasses import MISSING, fields, is_dataclass

import pytest
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from diffusion_framework.configs import CONF_DIR, SCHEMAS, compose_config
from diffusion_framework.env import make_env, make_teleop
from diffusion_framework.env.cameras.rigs import OpenCVCameraRig, SimCameraRig
from diffusion_framework.env.teleop.keyboard import KeyboardTeleop
from diffusion_framework.eval.ballot import SimBallot, make_ballot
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
                                          if g != "eval" and (g, n) != ("optimizer", "adamw")])
def test_no_yaml_restates_a_default_its_schema_holds(group, name):
    """Each default lives in its schema only: a group's yaml sets only what differs from it."""
    raw = OmegaConf.to_container(OmegaConf.load(f"{CONF_DIR}/{group}/{name}.yaml"))
    assert f"/schema/{group}/{name}@_here_" in raw.pop("defaults")
    defaults = _schema_defaults(SCHEMAS[group][name])
    restated = {k: v for k, v in _leaves(raw).items() if k in defaults and OmegaConf.create({"v": v}).v == defaults[k]}
    assert restated == {}, f"conf/{group}/{name}.yaml restates its schema's defaults {restated}"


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
