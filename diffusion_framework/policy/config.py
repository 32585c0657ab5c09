"""train.yaml's `policy:` block, typed: the DiffusionPolicy a run trains, as `policy.parts.make_policy`
builds it (train.yaml starts from `diffusion_framework.train_config.TrainConfig`, whose `policy` is this).

Only the composed config is typed: a policy file's stored config (plain JSON) is built by `make_policy`
as it is, so files written before a key existed still load (the constructors' defaults fill it in).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List


@dataclass
class DDPMSchedulerConfig:
    """`policy.noise_scheduler`: the diffusers DDPMScheduler of training (and of DDPM sampling), here with
    Diffusion Policy's values; `prediction_type`: epsilon (the noise) | sample (the clean chunk)."""

    _target_: str = "diffusers.DDPMScheduler"
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    prediction_type: str = "epsilon"


@dataclass
class DiffusionPolicyConfig:
    """`policy.*`: the observation and action windows and the task's shapes come from train.yaml's top level
    and the task; the encoder and denoiser from their groups. `rotation_6d`: learn poses with a 6-D
    rotation (false: raw rotation vectors); `rotation_normalization`: limits | identity (the 6-D rotation's
    components, in [-1, 1], are not stretched); `relative_position`: learn the chunk's positions as offsets
    from the arm's current position; `inference_scheduler` (ddim | ddpm | dpmsolver++ | unipc) and
    `num_inference_steps`: predict_action's default sampler, which eval may change."""

    _target_: str = "diffusion_framework.policy.diffusion_policy.DiffusionPolicy"
    shape_meta: Any = "${task.shape_meta}"
    image_size: List[int] = "${task.image_size}"  # type: ignore[assignment]  # an interpolation
    encoder: Any = "${encoder}"
    denoiser: Any = "${denoiser}"
    noise_scheduler: DDPMSchedulerConfig = field(default_factory=DDPMSchedulerConfig)
    horizon: int = "${horizon}"  # type: ignore[assignment]
    n_obs_steps: int = "${n_obs_steps}"  # type: ignore[assignment]
    n_action_steps: int = "${n_action_steps}"  # type: ignore[assignment]
    rotation_6d: bool = True
    rotation_normalization: str = "limits"
    relative_position: bool = False
    inference_scheduler: str = "ddim"
    num_inference_steps: int = 10
