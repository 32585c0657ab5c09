"""train.yaml's own settings, typed: `TrainConfig` (`/schema/main/train@_here_`) holds the top level of
the training config, beside its groups (task, encoder, denoiser, optimizer: each typed by its own schema)
and its blocks (training, ema, dataset, dataloader, val_dataloader: diffusion_framework/model/). A
misspelt key or a value of the wrong type, in train.yaml, in an experiment preset or on the command line,
is an error naming the key when the config is composed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from omegaconf import MISSING

from diffusion_framework.common.logging import DEFAULT_PROJECT
from diffusion_framework.policy.config import DiffusionPolicyConfig


@dataclass
class TrainLoggingConfig:
    """`logging.*`: wandb `mode` (offline | online | disabled) and `project`; `name` (null: the run dir
    relative to outputs/train) and `group` (null: a multirun's sweep dir, its runs side by side)."""

    mode: str = "offline"
    project: str = DEFAULT_PROJECT
    name: Optional[str] = None
    group: Optional[str] = None


@dataclass
class TrainConfig:
    """conf/train.yaml: the observation / action windows (eval reads these too), the seed, the policy, the
    logging, and the workspace that trains (`_target_`)."""

    task: Any = MISSING
    encoder: Any = MISSING
    denoiser: Any = MISSING
    optimizer: Any = MISSING
    dataset: Any = MISSING
    dataloader: Any = MISSING
    val_dataloader: Any = MISSING
    ema: Any = MISSING
    training: Any = MISSING
    _target_: str = "workspaces.train_diffusion_workspace.TrainDiffusionWorkspace"
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    seed: int = 42
    policy: DiffusionPolicyConfig = field(default_factory=DiffusionPolicyConfig)
    logging: TrainLoggingConfig = field(default_factory=TrainLoggingConfig)
