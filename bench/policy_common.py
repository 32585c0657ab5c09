"""Shared setup of the policy benchmarks: the four Table I architectures on synthetic inputs."""
from __future__ import annotations

import os
import time

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

try:
    from diffusion_framework.data.contract import ACTION_DIM, CAMERA_KEYS, POSE, PWM
except ModuleNotFoundError:  # a revision before the data contract (bench/baseline.py): the same values
    ACTION_DIM, CAMERA_KEYS, POSE, PWM = 7, ("camera_0", "camera_1"), slice(0, 6), 6

# Table I's architectures by their id (conf/experiment/table1/<id>.yaml), as encoder and denoiser choices
TABLE1_IDS = {("resnet18", "unet"): "res18_unet", ("resnet18", "transformer"): "res18_transformer",
              ("resnet34", "transformer"): "res34_transformer", ("fpn_resnet34", "transformer"): "fpn_transformer"}
TABLE1 = list(TABLE1_IDS)
IMAGE_SIZE = 96  # crop_ratio 0.875 -> 84x84
HORIZON, N_OBS_STEPS = 16, 2


def arch_name(encoder: str, denoiser: str) -> str:
    """The architecture's id (`--arch`, the JSON lines' `arch`)."""
    return TABLE1_IDS[(encoder, denoiser)]


def compose_arch(encoder: str, denoiser: str, extra: list[str] = (), image_size: int = IMAGE_SIZE,
                 n_obs_steps: int = N_OBS_STEPS) -> DictConfig:
    """conf/train.yaml for one architecture at the paper's sizes (96x96 cameras, horizon 16)."""
    overrides = [f"encoder={encoder}", f"denoiser={denoiser}", f"task.image_size=[{image_size},{image_size}]",
                 f"horizon={HORIZON}", f"n_obs_steps={n_obs_steps}", "training.device=cpu",
                 "logging.mode=disabled", *extra]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # this revision's tree (bench/baseline.py)
    if os.path.isfile(os.path.join(root, "diffusion_framework", "configs.py")):
        from diffusion_framework.configs import compose_config
        return compose_config("train", overrides)
    with initialize_config_dir(config_dir=os.path.join(root, "conf"), version_base="1.3"):  # before typed configs
        return compose(config_name="train", overrides=overrides)


def synthetic_raw(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 7) plausible RAW pose (rotation vector) + PWM values."""
    pos = rng.uniform(0.2, 0.6, (n, 3))
    rot = np.array([2.5, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, (n, 3))
    return np.concatenate([pos, rot, rng.uniform(200, 1000, (n, 1))], axis=1).astype(np.float32)


def fit_synthetic_normalizer(policy: torch.nn.Module, seed: int = 0, n_windows: int = 100) -> None:
    rng = np.random.default_rng(seed)
    policy.fit_normalizer({
        "action": synthetic_raw(n_windows * policy.horizon, rng).reshape(n_windows, policy.horizon, ACTION_DIM),
        "state": synthetic_raw(n_windows * policy.n_obs_steps, rng).reshape(n_windows, policy.n_obs_steps, ACTION_DIM)})


def synthetic_batch(batch: int, seed: int = 0, image_size: int = IMAGE_SIZE, n_obs_steps: int = N_OBS_STEPS) -> dict:
    """A training batch {"obs": ..., "action": ...} in the dataset's format."""
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    image = (batch, n_obs_steps, 3, image_size, image_size)
    return {
        "obs": {**{cam: torch.rand(image, generator=g) for cam in CAMERA_KEYS},
                "state": torch.from_numpy(synthetic_raw(batch * n_obs_steps, rng).reshape(batch, n_obs_steps, ACTION_DIM))},
        "action": torch.from_numpy(synthetic_raw(batch * HORIZON, rng).reshape(batch, HORIZON, ACTION_DIM)),
    }


def profile_parts(fn, labels: list[str], repeats: int, nested: dict[str, list[str]] | None = None) -> dict:
    """Milliseconds per call of `fn` spent in each of its torch.profiler labels (`record_function`),
    over `repeats` calls after one warm-up. A label's time excludes the labels nested in it
    (`nested`: parent -> children); "other" is the rest of the wall time."""
    fn()
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        wall_ms = (time.perf_counter() - start) * 1e3 / repeats
    total = {label: 0.0 for label in labels}
    for event in prof.key_averages():
        if event.key in total:
            total[event.key] += event.cpu_time_total / 1e3 / repeats
    nested = nested or {}
    children = {c for cs in nested.values() for c in cs}
    parts = {label: total[label] - sum(total[c] for c in nested.get(label, ())) for label in labels}
    parts["other"] = wall_ms - sum(total[label] for label in labels if label not in children)
    return {"wall_ms": round(wall_ms, 1), "ms": {k: round(v, 1) for k, v in parts.items()},
            "share": {k: round(v / wall_ms, 3) for k, v in parts.items()}}


def synthetic_loader(cfg: DictConfig, batch: int, n_episodes: int = 4, n_steps: int = 64) -> torch.utils.data.DataLoader:
    """The training DataLoader (uint8 images, in memory) over a replay buffer of random episodes
    shaped as `cfg`'s task: what the "data" part of a training step costs."""
    from diffusion_framework.data.dataset import EpisodeDataset
    from diffusion_framework.data.replay_buffer import ReplayBuffer

    rng = np.random.default_rng(0)
    h, w = cfg.task.image_size
    buffer = ReplayBuffer.in_memory()
    for ep in range(n_episodes):
        raw = synthetic_raw(n_steps, rng)
        buffer.add_episode({
            "timestamp": 0.1 * np.arange(n_steps), "robot_eef_pose": raw[:, POSE], "robot_gripper_pwm": raw[:, PWM:],
            "action": synthetic_raw(n_steps, rng),
            **{cam: rng.integers(0, 256, (n_steps, h, w, 3), dtype=np.uint8) for cam in CAMERA_KEYS},
        }, dict(operator="bench", task="bench", case=ep, camera_setup="default", start_time=float(ep), fps=10.0,
                success=True))
    dataset = EpisodeDataset(buffer, OmegaConf.to_container(cfg.task.shape_meta, resolve=True), cfg.horizon,
                             cfg.n_obs_steps, cfg.n_action_steps, image_dtype="uint8")
    return torch.utils.data.DataLoader(dataset, batch_size=batch, shuffle=True, num_workers=0, drop_last=True)


def machine(threads: int) -> dict:
    """The machine a bench's figures come from: its CPU model (lscpu), the torch threads and version."""
    return {"cpu": os.popen("lscpu | sed -n 's/^Model name: *//p'").read().strip() or "unknown",
            "threads": threads, "torch": torch.__version__}
