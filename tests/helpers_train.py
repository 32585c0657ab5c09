"""Shared helpers of the training tests: synthetic replay buffers and tiny Hydra configs."""
from __future__ import annotations

import os

import numpy as np
from omegaconf import DictConfig

from diffusion_framework.configs import compose_with_choices
from diffusion_framework.data.replay_buffer import ReplayBuffer

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMAGE_SIZE = 16
ENCODERS = ("resnet18", "resnet34", "fpn_resnet34")
DENOISERS = ("unet", "transformer")
TINY_DENOISER = {
    "unet": ["denoiser.down_dims=[16,32]", "denoiser.step_embed_dim=16", "denoiser.kernel_size=3"],
    "transformer": ["denoiser.n_layers=1", "denoiser.width=32", "denoiser.n_heads=2", "denoiser.p_drop_attn=0.0"],
}


def synthetic_episode(rng: np.random.Generator, length: int, size: int = IMAGE_SIZE) -> dict[str, np.ndarray]:
    """An arm moving in a straight line to a random goal, closing the gripper half-way.

    camera_0 shows a bright square where the end effector is (x, y); camera_1 is as bright as the
    gripper PWM, so the images carry the state and a policy can learn from them.
    """
    start, goal = rng.uniform(0.2, 0.6, 3), rng.uniform(0.2, 0.6, 3)
    s = np.linspace(0.0, 1.0, length + 1)[:, None]
    pos = start + s * (goal - start)
    rotvec = np.array([2.2, 0.0, 0.0]) + s * rng.uniform(-0.3, 0.3, 3)
    pwm = (s > 0.5).astype(np.float64) * 800.0 + 200.0
    pose = np.concatenate([pos, rotvec], axis=1).astype(np.float32)
    cam0 = np.zeros((length, size, size, 3), np.uint8)
    cam1 = np.zeros((length, size, size, 3), np.uint8)
    for t in range(length):
        r, c = ((pos[t, :2] - 0.2) / 0.4 * (size - 6)).astype(int)
        cam0[t, r : r + 6, c : c + 6] = 255
        cam1[t] = np.uint8(pwm[t, 0] / 1000.0 * 255)
    return {
        "timestamp": np.arange(length, dtype=np.float64) * 0.1,
        "robot_eef_pose": pose[:-1],
        "robot_gripper_pwm": pwm[:-1].astype(np.float32),
        "action": np.concatenate([pose[1:], pwm[1:]], axis=1).astype(np.float32),  # target = next state
        "camera_0": cam0,
        "camera_1": cam1,
    }


def make_buffer(path: str | os.PathLike, n_episodes: int = 4, length: int = 16, seed: int = 0,
                task: str = "synthetic") -> str:
    """Write a small replay buffer of synthetic episodes at `path`; returns the path."""
    rng = np.random.default_rng(seed)
    rb = ReplayBuffer.create(path)
    try:
        for i in range(n_episodes):
            meta = {"operator": "synth", "arranger": "zoe", "task": task, "case": i % 2, "camera_setup": "fixed",
                    "start_time": 1.7e9 + i, "fps": 10.0, "success": True}
            rb.add_episode(synthetic_episode(rng, length), meta)
    finally:
        rb.close()
    return str(path)


def tiny_overrides(dataset_paths: list[str], encoder: str = "resnet18", denoiser: str = "unet") -> list[str]:
    """Overrides that make any encoder x denoiser train in a second on the synthetic buffers: the
    trunk keeps two ResNet stages (`encoder.stages=2`, 0.7 M of ResNet18's 11 M weights, whose two last
    stages cost most of the backward pass at 16x16 and most of a checkpoint's 150 MB)."""
    return [
        f"encoder={encoder}", "encoder.stages=2", f"denoiser={denoiser}", *TINY_DENOISER[denoiser],
        f"task.image_size=[{IMAGE_SIZE},{IMAGE_SIZE}]", "horizon=8", "n_obs_steps=2", "n_action_steps=4",
        "dataloader.batch_size=8", "dataloader.num_workers=0",
        "val_dataloader.batch_size=8", "val_dataloader.num_workers=0",
        "dataset.val_ratio=0.25", "training.device=cpu", "optimizer.lr_warmup_steps=2",
        "training.num_epochs=2", "logging.mode=disabled",
        "training.dataset_paths=[" + ",".join(str(p) for p in dataset_paths) + "]",
    ]


def compose_train(overrides: list[str]) -> DictConfig:
    """conf/train.yaml composed with `overrides`, as `python train.py <overrides>` would."""
    return compose_with_choices("train", overrides)[0]


def train_workspace(overrides: list[str], output_dir: str | os.PathLike):
    """The workspace `python train.py <overrides>` runs, writing into `output_dir`."""
    from workspaces.train_diffusion_workspace import TrainDiffusionWorkspace

    cfg, choices = compose_with_choices("train", overrides)
    return TrainDiffusionWorkspace(cfg, output_dir=os.fspath(output_dir), choices=choices)
