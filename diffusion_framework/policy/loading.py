"""Rebuild a trained policy from a checkpoint's own config (no workspace import needed)."""
from __future__ import annotations

import hydra
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from diffusion_framework.common.checkpoint import load_checkpoint
from diffusion_framework.policy.diffusion_policy import DiffusionPolicy


def load_policy(ckpt_path: str, use_ema: bool = True,
                device: str | torch.device = "cpu") -> tuple[DiffusionPolicy, DictConfig]:
    """-> (policy in eval mode on `device`, the run's config). EMA weights unless use_ema=False."""
    payload = load_checkpoint(ckpt_path)
    cfg = OmegaConf.create(payload["cfg"])
    with open_dict(cfg):
        cfg.policy.encoder.pretrained_path = None  # the weights come from the checkpoint
    policy: DiffusionPolicy = hydra.utils.instantiate(cfg.policy)
    key = "ema_model" if use_ema and payload.get("ema_model") is not None else "model"
    policy.load_state_dict(payload[key])
    return policy.to(device).eval(), cfg
