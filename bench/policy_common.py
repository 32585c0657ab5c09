"""Shared setup of the policy benchmarks: the four Table I architectures on synthetic inputs."""
from __future__ import annotations

import os

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

CONF_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "conf")
TABLE1 = [("resnet18", "unet"), ("resnet18", "transformer"), ("resnet34", "transformer"),
          ("fpn_resnet34", "transformer")]
IMAGE_SIZE = 96  # crop_ratio 0.875 -> 84x84
HORIZON, N_OBS_STEPS = 16, 2


def arch_name(encoder: str, denoiser: str) -> str:
    return f"{encoder}-{denoiser}"


def compose_arch(encoder: str, denoiser: str, extra: list[str] = (), image_size: int = IMAGE_SIZE,
                 n_obs_steps: int = N_OBS_STEPS) -> DictConfig:
    """conf/train.yaml for one architecture at the paper's sizes (96x96 cameras, horizon 16)."""
    overrides = [f"encoder={encoder}", f"denoiser={denoiser}", f"task.image_size=[{image_size},{image_size}]",
                 f"horizon={HORIZON}", f"n_obs_steps={n_obs_steps}", "training.device=cpu",
                 "logging.mode=disabled", *extra]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def synthetic_raw(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 7) plausible RAW pose (rotation vector) + PWM values."""
    pos = rng.uniform(0.2, 0.6, (n, 3))
    rot = np.array([2.5, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, (n, 3))
    return np.concatenate([pos, rot, rng.uniform(200, 1000, (n, 1))], axis=1).astype(np.float32)


def fit_synthetic_normalizer(policy: torch.nn.Module, seed: int = 0, n_windows: int = 100) -> None:
    rng = np.random.default_rng(seed)
    policy.fit_normalizer({
        "action": synthetic_raw(n_windows * policy.horizon, rng).reshape(n_windows, policy.horizon, 7),
        "state": synthetic_raw(n_windows * policy.n_obs_steps, rng).reshape(n_windows, policy.n_obs_steps, 7)})


def synthetic_batch(batch: int, seed: int = 0, image_size: int = IMAGE_SIZE, n_obs_steps: int = N_OBS_STEPS) -> dict:
    """A training batch {"obs": ..., "action": ...} in the dataset's format."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    image = (batch, n_obs_steps, 3, image_size, image_size)
    return {
        "obs": {"camera_0": torch.rand(image, generator=g), "camera_1": torch.rand(image, generator=g),
                "state": torch.from_numpy(synthetic_raw(batch * n_obs_steps, rng).reshape(batch, n_obs_steps, 7))},
        "action": torch.from_numpy(synthetic_raw(batch * HORIZON, rng).reshape(batch, HORIZON, 7)),
    }
