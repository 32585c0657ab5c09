"""The typed configs behind conf/: each component's yaml starts from one of these schemas.

A schema holds the component's defaults (its only copy) and its types; Hydra merges the yaml and
the command line onto it, so a misspelt key or a value of the wrong type is an error naming the
key before anything runs. Call `register_configs()` before composing (the entry points and the test
helpers do); the yaml files name the schemas as `/schema/<group>/<name>@_here_`. Every group is typed
(a polymorphic one, encoder or denoiser, by one schema per option), and so is each entry point's top level
(`main`), so a key an experiment preset (`@package _global_`) misspells fails where it lands. The settings
of the entry points (train.yaml's and eval_real.yaml's blocks, the main configs' own keys: `VALIDATED`) are
range-checked by `validate` too, which `compose_config` and each entry point's main run first.
"""
from __future__ import annotations

import functools
import os
from dataclasses import fields

from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict

from diffusion_framework.common.manifest import architecture_id
from diffusion_framework.common.paths import CONF_DIR
from diffusion_framework.env.cameras.rigs import OpenCVCameraRig, RealSenseCameraRig, SimCameraRig
from diffusion_framework.env.collection import CollectConfig
from diffusion_framework.env.config import RealEnvConfig, SimEnvConfig
from diffusion_framework.env.robots.franka import FrankaConfig
from diffusion_framework.env.robots.sim_robot import SimArmConfig
from diffusion_framework.env.robots.ur import URArmConfig
from diffusion_framework.env.task_config import TaskConfig
from diffusion_framework.env.teleop.keyboard import KeyboardTeleopConfig
from diffusion_framework.env.teleop.quest import QuestTeleopConfig
from diffusion_framework.env.teleop.scripted import ScriptedTeleopConfig
from diffusion_framework.env.teleop.spacemouse import SpaceMouseTeleopConfig
from diffusion_framework.eval.ballot import SimBallotConfig, TerminalBallotConfig, WebBallotConfig
from diffusion_framework.eval.deploy import DeployConfig
from diffusion_framework.studies.camera_placement import CameraPlacement
from diffusion_framework.studies.demo_scaling import DemoScaling
from diffusion_framework.studies.multitask_finetune import MultitaskFinetune
from diffusion_framework.studies.scale import Scale
from diffusion_framework.studies.table1 import Table1
from diffusion_framework.eval.evaluate import EvalPolicyConfig, EvalRealConfig
from diffusion_framework.eval.rollout import RolloutConfig
from diffusion_framework.eval.wandb_report import EvalLoggingConfig
from diffusion_framework.model.ema import EMAConfig
from diffusion_framework.model.encoders import FPNEncoderConfig, ResNetEncoderConfig
from diffusion_framework.model.optimizer import AdamWRecipeConfig
from diffusion_framework.model.training_config import (DataLoaderConfig, DatasetConfig, TrainingConfig,
                                                       ValDataLoaderConfig)
from diffusion_framework.model.transformer import TransformerDenoiserConfig
from diffusion_framework.model.unet1d import ConditionalUnet1DConfig
from diffusion_framework.train_config import TrainConfig

SCHEMAS = {
    "env": {"sim": SimEnvConfig, "real": RealEnvConfig},
    "robot": {"sim": SimArmConfig, "franka": FrankaConfig, "ur": URArmConfig},
    "camera": {"sim": SimCameraRig, "opencv": OpenCVCameraRig, "realsense": RealSenseCameraRig},
    "teleop": {"scripted": ScriptedTeleopConfig, "keyboard": KeyboardTeleopConfig,
               "spacemouse": SpaceMouseTeleopConfig, "quest": QuestTeleopConfig},
    "ballot": {"sim": SimBallotConfig, "terminal": TerminalBallotConfig, "web": WebBallotConfig},
    "optimizer": {"adamw": AdamWRecipeConfig},
    "task": {"base": TaskConfig},  # every conf/task/*.yaml: /schema/task/base@_here_
    "encoder": {"resnet18": ResNetEncoderConfig, "resnet34": ResNetEncoderConfig, "fpn_resnet34": FPNEncoderConfig},
    "denoiser": {"unet": ConditionalUnet1DConfig, "transformer": TransformerDenoiserConfig},
    "eval": {"policy": EvalPolicyConfig, "rollout": RolloutConfig, "logging": EvalLoggingConfig},
    "study": {"table1": Table1, "demo_scaling": DemoScaling, "multitask_finetune": MultitaskFinetune,
              "camera_placement": CameraPlacement},
    "study/scale": {"paper": Scale, "cpu_small": Scale, "cpu": Scale},
    "train": {"training": TrainingConfig, "ema": EMAConfig, "dataset": DatasetConfig, "dataloader": DataLoaderConfig,
              "val_dataloader": ValDataLoaderConfig},
    # the entry points' own keys: train.yaml's (beside its groups and blocks), collect.yaml's, ...
    "main": {"train": TrainConfig, "collect": CollectConfig, "eval_real": EvalRealConfig, "deploy": DeployConfig},
}
VALIDATED = (*SCHEMAS["train"].values(), *SCHEMAS["eval"].values(), *SCHEMAS["main"].values())
_UNSET = object()


def task_names_from_overrides(overrides: list[str] | ListConfig | None) -> list[str] | None:
    """The tasks of a `task=[a,b]` command-line override, or None if `task` is not a list."""
    for override in OverridesParser.create().parse_overrides(list(overrides or [])):
        if override.key_or_group == "task":
            value = override.value()
            return [str(v) for v in value] if isinstance(value, list) else None
    return None


def task_tag(overrides: list[str] | ListConfig | None, default: str) -> str:
    """Run-dir name of the task(s): `default`, or `a+b` for `task=[a,b]`."""
    names = task_names_from_overrides(overrides)
    return "+".join(names) if names else default


# train.yaml's run dir names its task(s) and architecture; registered on import, so whatever composes (an
# entry point, a SLURM job unpickling its launcher, a test) has them before Hydra starts
if not OmegaConf.has_resolver("df_task_tag"):
    OmegaConf.register_new_resolver("df_task_tag", task_tag)
if not OmegaConf.has_resolver("df_arch_tag"):
    OmegaConf.register_new_resolver("df_arch_tag", architecture_id)


@functools.cache
def register_configs() -> None:
    """Store every schema in Hydra's ConfigStore, once per process: later calls return at once (storing
    the 41 schemas again cost a third of each `compose_config`)."""
    store = ConfigStore.instance()
    for group, schemas in SCHEMAS.items():
        for name, node in schemas.items():
            store.store(group=f"schema/{group}", name=name, node=node)


def validate(cfg: DictConfig) -> DictConfig:
    """`cfg`, once the main config and each of its blocks typed by a `VALIDATED` schema is built from its
    values, so the schema's `__post_init__` refuses a value out of range: a ConfigCompositionException
    of one line, `training.grad_clip_norm=nan: expected null or a finite number > 0`, before anything
    runs or is written. Mappings under a node (env, task: checked where they are built; dataset.filters)
    and values not set yet (???, or an interpolation to one) are left out."""
    _check(cfg, "")
    for key in cfg:
        _check(_value(cfg, str(key)), f"{key}.")
    return cfg


def _value(node: DictConfig, key: str):
    """node.key resolved, `_UNSET` where it is ??? or an interpolation that cannot be resolved yet."""
    return OmegaConf.select(node, key, default=_UNSET, throw_on_resolution_failure=False)


def _check(node, prefix: str) -> None:
    schema = OmegaConf.get_type(node) if isinstance(node, DictConfig) else None
    if schema not in VALIDATED:
        return
    values = {f.name: _value(node, f.name) for f in fields(schema)}
    values = {k: OmegaConf.to_container(v, resolve=True) if isinstance(v, ListConfig) else v
              for k, v in values.items() if v is not _UNSET and not isinstance(v, DictConfig)}
    try:
        schema(**values)
    except ValueError as err:
        raise ConfigCompositionException(f"{prefix}{err}") from None


def compose_with_choices(name: str, overrides: list[str] = (),
                         config_dir: str = CONF_DIR) -> tuple[DictConfig, dict[str, str | None]]:
    """conf/<name>.yaml composed with `overrides` as `python <name>.py <overrides>` would compose it,
    outside Hydra's main, and its config group choices (encoder=..., denoiser=...)."""
    register_configs()
    with initialize_config_dir(config_dir=os.path.abspath(config_dir), version_base="1.3"):
        cfg = compose(config_name=name, overrides=list(overrides), return_hydra_config=True)
    choices = OmegaConf.to_container(cfg.hydra.runtime.choices)
    with open_dict(cfg):
        del cfg["hydra"]
    return validate(cfg), choices


def compose_config(name: str, overrides: list[str] = (), config_dir: str = CONF_DIR) -> DictConfig:
    """conf/<name>.yaml composed with `overrides`, as `python <name>.py <overrides>` would compose it."""
    return compose_with_choices(name, overrides, config_dir)[0]
