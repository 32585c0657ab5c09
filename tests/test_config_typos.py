"""A misspelt key fails when the config is composed, naming the key, wherever it is written: in a group's
yaml, in an experiment preset that lands on the group, or in a main config. (Command-line typos:
test_configs.py.) And the typing is the composed config's only: a policy file's stored config, written
before a key existed, still builds its policy."""
import os
import re
import shutil

import pytest
import torch
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from diffusion_framework.common.paths import CONF_DIR
from diffusion_framework.configs import compose_config
from diffusion_framework.policy.loading import build_policy, load_policy, write_policy_file
from diffusion_framework.policy.parts import make_policy
from helpers_train import TINY_DENOISER

REQUIRED = {"train": [], "collect": ["operator=t"], "eval_real": ["run_dir=x"]}


@pytest.fixture
def conf(tmp_path):
    """A copy of conf/ the test may add presets and tasks to (the user's own config dir)."""
    shutil.copytree(CONF_DIR, tmp_path / "conf")
    return tmp_path / "conf"


def composing_fails_naming(conf, name: str, overrides: list[str], key: str, schema: str) -> None:
    with pytest.raises(ConfigCompositionException) as err:
        compose_config(name, [*REQUIRED[name], *overrides], config_dir=str(conf))
    text = f"{err.value}\n{err.value.__cause__}"
    assert re.search(rf"full_key: {re.escape(key)}\b", text), text
    assert schema in text, text


def preset(conf, name: str, body: str) -> str:
    (conf / "experiment" / f"{name}.yaml").write_text(f"# @package _global_\n{body}\n")
    return f"experiment={name}"


# ---- one per group: the typo in a preset, where it lands ---------------------------------------------------
@pytest.mark.parametrize("body, key, schema", [
    ("training: {max_stepz: 5}", "training.max_stepz", "TrainingConfig"),
    ("dataset: {val_ratoi: 0.1}", "dataset.val_ratoi", "DatasetConfig"),
    ("task: {n_casez: 4}", "task.n_casez", "TaskConfig"),
    ("task: {sim: {jiter_m: 0.0}}", "task.sim.jiter_m", "SimTaskConfig"),
    ("task: {paper: {n_demoz: 3}}", "task.paper.n_demoz", "PaperFacts"),
    ("task: {shape_meta: {acton: {shape: [7]}}}", "task.shape_meta.acton", "ShapeMeta"),
    ("encoder: {poool: avg}", "encoder.poool", "ResNetEncoderConfig"),
    ("denoiser: {n_layerz: 2}", "denoiser.n_layerz", "TransformerDenoiserConfig"),
    ("n_obs_stepz: 1", "n_obs_stepz", "TrainConfig"),
    ("policy: {relative_positon: true}", "policy.relative_positon", "DiffusionPolicyConfig"),
    ("policy: {noise_scheduler: {prediction_typ: sample}}", "policy.noise_scheduler.prediction_typ",
     "DDPMSchedulerConfig"),
    ("logging: {mdoe: online}", "logging.mdoe", "TrainLoggingConfig"),
    ("optimizer: {lr_warmup_stepz: 5}", "optimizer.lr_warmup_stepz", "AdamWRecipeConfig"),
])
def test_a_typo_in_an_experiment_preset_fails_where_it_lands(conf, body, key, schema):
    composing_fails_naming(conf, "train", [preset(conf, "typo", body)], key, schema)


def test_a_typo_in_a_preset_for_another_encoder_or_denoiser_names_that_ones_schema(conf):
    typo = preset(conf, "typo", "encoder: {fpn_channelz: 64}\n")
    composing_fails_naming(conf, "train", [typo, "encoder=fpn_resnet34"], "encoder.fpn_channelz", "FPNEncoderConfig")
    typo = preset(conf, "typo2", "denoiser: {down_dimz: [8]}\n")
    composing_fails_naming(conf, "train", [typo, "denoiser=unet"], "denoiser.down_dimz", "ConditionalUnet1DConfig")


def test_a_wrong_type_in_a_preset_fails_naming_the_key(conf):
    for body, key in [("encoder: {stages: many}", "encoder.stages"), ("task: {n_cases: lots}", "task.n_cases"),
                      ("horizon: long", "horizon")]:
        composing_fails_naming(conf, "train", [preset(conf, "wrong", body)], key, "Config")


def test_a_nested_preset_of_presets_is_checked_too(conf):
    """cpu_long builds on cpu_demo on cpu_small: a typo at the top of the chain still fails."""
    text = (conf / "experiment" / "cpu_small.yaml").read_text().replace("  stages: 2", "  stagez: 2")
    (conf / "experiment" / "cpu_small.yaml").write_text(text)
    composing_fails_naming(conf, "train", ["experiment=cpu_long"], "encoder.stagez", "ResNetEncoderConfig")


# ---- one per group: the typo in the group's own yaml -------------------------------------------------------
def test_a_typo_in_a_task_yaml_fails_for_training_and_for_collection(conf):
    text = (conf / "task" / "pick_place.yaml").read_text()
    (conf / "task" / "my_task.yaml").write_text(text.replace("n_cases: 10", "n_casez: 10"))
    for name in ("train", "collect"):
        composing_fails_naming(conf, name, ["task=my_task"], "task.n_casez", "TaskConfig")
    (conf / "task" / "my_sim_task.yaml").write_text(text.replace("  task: pick_place", "  tsak: pick_place"))
    composing_fails_naming(conf, "collect", ["task=my_sim_task"], "task.sim.tsak", "SimTaskConfig")


@pytest.mark.parametrize("group, name, line, key, schema", [
    ("encoder", "resnet34", "pooling: avg", "encoder.pooling", "ResNetEncoderConfig"),
    ("encoder", "fpn_resnet34", "fpn_channel: 64", "encoder.fpn_channel", "FPNEncoderConfig"),
    ("denoiser", "unet", "kernel: 3", "denoiser.kernel", "ConditionalUnet1DConfig"),
    ("denoiser", "transformer", "n_head: 2", "denoiser.n_head", "TransformerDenoiserConfig"),
])
def test_a_typo_in_an_encoder_or_denoiser_yaml_fails_naming_the_key(conf, group, name, line, key, schema):
    with open(conf / group / f"{name}.yaml", "a") as f:
        f.write(f"{line}\n")
    composing_fails_naming(conf, "train", [f"{group}={name}"], key, schema)


def test_a_typo_in_train_yaml_or_its_blocks_fails_naming_the_key(conf):
    base = (conf / "train.yaml").read_text()
    for extra, key, schema in [("seeed: 1", "seeed", "TrainConfig"),
                               ("training:\n  num_epoch: 3", "training.num_epoch", "TrainingConfig"),
                               ("dataset:\n  in_memroy: false", "dataset.in_memroy", "DatasetConfig")]:
        (conf / "train.yaml").write_text(base.replace("\nhydra:\n", f"\n{extra}\n\nhydra:\n", 1))
        composing_fails_naming(conf, "train", [], key, schema)


def test_a_typo_in_collect_yaml_fails_naming_the_key(conf):
    with open(conf / "collect.yaml", "a") as f:
        f.write("n_episodez: 3\n")
    composing_fails_naming(conf, "collect", [], "n_episodez", "CollectConfig")


def test_a_typo_in_eval_real_yaml_fails_naming_the_key(conf):
    with open(conf / "eval_real.yaml", "a") as f:
        f.write("rollout:\n  time_limt_s: 3\n")
    composing_fails_naming(conf, "eval_real", [], "rollout.time_limt_s", "RolloutConfig")
    (conf / "eval_real.yaml").write_text((conf / "eval_real.yaml").read_text().replace("rollout:\n  time_limt_s: 3\n",
                                                                                       "n_trialz: 3\n"))
    composing_fails_naming(conf, "eval_real", [], "n_trialz", "EvalRealConfig")


def test_the_shipped_presets_tasks_and_architectures_compose():
    for overrides in (["experiment=cpu_demo"], ["experiment=cpu_long"], ["experiment=cpu_small"],
                      ["experiment=table1_ablation"], ["+experiment/table1=fpn_transformer"],
                      ["task=[pick_place,block_pick]"], ["encoder=resnet34", "denoiser=unet"]):
        compose_config("train", overrides)


# ---- policy files written before a key existed still load --------------------------------------------------
TINY = ["encoder=resnet18", "denoiser=unet", *TINY_DENOISER["unet"], "task.image_size=[16,16]", "horizon=8",
        "n_action_steps=4"]


def test_a_policy_file_whose_config_lacks_keys_the_schemas_now_declare_still_loads(tmp_path):
    config = OmegaConf.to_container(compose_config("train", TINY), resolve=True)
    policy = make_policy(config["policy"])
    old = {"policy": {k: v for k, v in config["policy"].items()
                      if k not in ("rotation_normalization", "relative_position", "inference_scheduler")},
           "task": {k: v for k, v in config["task"].items() if k not in ("paper", "sim")}}
    old["policy"]["encoder"] = {k: v for k, v in config["policy"]["encoder"].items()
                                if k not in ("stem_maxpool", "stages", "feature_dim", "pool", "num_keypoints")}
    ckpt = tmp_path / "checkpoints" / "epoch=0001.ckpt"
    os.makedirs(ckpt.parent)
    write_policy_file(str(tmp_path / "checkpoints" / "epoch=0001.safetensors"), policy, old, "ema_model")
    loaded, cfg = load_policy(str(ckpt))
    assert cfg.policy.encoder == old["policy"]["encoder"] and "stages" not in cfg.policy.encoder
    state = policy.state_dict()
    assert all(torch.equal(state[k], v) for k, v in loaded.state_dict().items()) and state.keys() == \
        loaded.state_dict().keys()
    rebuilt, _ = build_policy(old, state, "cpu")  # the plain dict, no schema anywhere
    assert type(rebuilt.denoiser) is type(policy.denoiser) and rebuilt.encoder.out_dim == policy.encoder.out_dim
