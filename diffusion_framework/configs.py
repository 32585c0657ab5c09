"""The typed configs behind conf/: each component's yaml starts from one of these schemas.

A schema holds the component's defaults (its only copy) and its types; Hydra merges the yaml and
the command line onto it, so a misspelt key or a value of the wrong type is an error naming the
key before anything runs. Call `register_configs()` before composing (the entry points and the test
helpers do); the yaml files name the schemas as `/schema/<group>/<name>@_here_`.
"""
from __future__ import annotations

import os

from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf, open_dict

from diffusion_framework.env.cameras.rigs import OpenCVCameraRig, RealSenseCameraRig, SimCameraRig
from diffusion_framework.env.config import RealEnvConfig, SimEnvConfig
from diffusion_framework.env.robots.franka import FrankaConfig
from diffusion_framework.env.robots.sim_robot import SimArm
from diffusion_framework.env.robots.ur import URArm
from diffusion_framework.env.teleop.keyboard import KeyboardTeleopConfig
from diffusion_framework.env.teleop.quest import QuestTeleopConfig
from diffusion_framework.env.teleop.scripted import ScriptedTeleopConfig
from diffusion_framework.env.teleop.spacemouse import SpaceMouseTeleopConfig
from diffusion_framework.eval.ballot import SimBallotConfig, TerminalBallotConfig, WebBallotConfig
from diffusion_framework.experiments.camera_placement import CameraPlacement
from diffusion_framework.experiments.demo_scaling import DemoScaling
from diffusion_framework.experiments.multitask_finetune import MultitaskFinetune
from diffusion_framework.experiments.scale import Scale
from diffusion_framework.experiments.table1 import Table1
from diffusion_framework.eval.evaluate import EvalPolicyConfig
from diffusion_framework.eval.rollout import RolloutConfig
from diffusion_framework.eval.wandb_report import EvalLoggingConfig
from diffusion_framework.model.optimizer import AdamWRecipeConfig

CONF_DIR = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "conf"))

SCHEMAS = {
    "env": {"sim": SimEnvConfig, "real": RealEnvConfig},
    "robot": {"sim": SimArm, "franka": FrankaConfig, "ur": URArm},
    "camera": {"sim": SimCameraRig, "opencv": OpenCVCameraRig, "realsense": RealSenseCameraRig},
    "teleop": {"scripted": ScriptedTeleopConfig, "keyboard": KeyboardTeleopConfig,
               "spacemouse": SpaceMouseTeleopConfig, "quest": QuestTeleopConfig},
    "ballot": {"sim": SimBallotConfig, "terminal": TerminalBallotConfig, "web": WebBallotConfig},
    "optimizer": {"adamw": AdamWRecipeConfig},
    "eval": {"policy": EvalPolicyConfig, "rollout": RolloutConfig, "logging": EvalLoggingConfig},
    "study": {"table1": Table1, "demo_scaling": DemoScaling, "multitask_finetune": MultitaskFinetune,
              "camera_placement": CameraPlacement},
    "study/scale": {"paper": Scale, "cpu_small": Scale},
}


def register_configs() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent)."""
    store = ConfigStore.instance()
    for group, schemas in SCHEMAS.items():
        for name, node in schemas.items():
            store.store(group=f"schema/{group}", name=name, node=node)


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
    return cfg, choices


def compose_config(name: str, overrides: list[str] = (), config_dir: str = CONF_DIR) -> DictConfig:
    """conf/<name>.yaml composed with `overrides`, as `python <name>.py <overrides>` would compose it."""
    return compose_with_choices(name, overrides, config_dir)[0]
