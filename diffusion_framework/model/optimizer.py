"""AdamW recipes as Diffusion Policy trains its policies (conf/optimizer/<denoiser>.yaml)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from omegaconf import MISSING


def parameter_groups(model: torch.nn.Module, weight_decay: float, denoiser_weight_decay: float) -> list[dict]:
    """AdamW groups as Diffusion Policy forms them: the encoder decays by `weight_decay`, the denoiser's
    weight matrices by `denoiser_weight_decay`; its biases, norms and position embeddings never decay."""
    encoder, decay, no_decay = [], [], []
    for name, param in model.named_parameters():
        if not name.startswith("denoiser."):
            encoder.append(param)
        elif param.ndim < 2 or name.endswith("_pos"):
            no_decay.append(param)
        else:
            decay.append(param)
    return [{"params": encoder, "weight_decay": float(weight_decay)},
            {"params": decay, "weight_decay": float(denoiser_weight_decay)},
            {"params": no_decay, "weight_decay": 0.0}]


class AdamWRecipe:
    """An AdamW over a policy's parameter groups and the learning-rate warm-up that goes with it."""

    def __init__(self, *, lr: float, betas, eps: float, weight_decay: float, denoiser_weight_decay: float,
                 lr_warmup_steps: int, fused: bool):
        if not (lr >= 0 and eps > 0 and lr_warmup_steps >= 0 and len(betas) == 2):
            raise ValueError(f"optimizer: need lr >= 0, eps > 0, lr_warmup_steps >= 0 and two betas, got "
                             f"lr={lr}, eps={eps}, lr_warmup_steps={lr_warmup_steps}, betas={list(betas)}")
        self.lr, self.betas, self.eps, self.fused = float(lr), tuple(float(b) for b in betas), float(eps), bool(fused)
        self.weight_decay, self.denoiser_weight_decay = float(weight_decay), float(denoiser_weight_decay)
        self.lr_warmup_steps = int(lr_warmup_steps)

    def build(self, model: torch.nn.Module) -> torch.optim.AdamW:
        return torch.optim.AdamW(parameter_groups(model, self.weight_decay, self.denoiser_weight_decay),
                                 lr=self.lr, betas=self.betas, eps=self.eps, fused=self.fused)


@dataclass
class AdamWRecipeConfig:
    """`weight_decay`: the encoder's weight matrices; `denoiser_weight_decay`: the denoiser's (biases,
    norms and position embeddings never decay). `fused`: one AdamW kernel over all parameters (CPU and
    CUDA); false: a per-tensor loop. Each denoiser's recipe sets betas, its decay and its warm-up."""

    _target_: str = "diffusion_framework.model.optimizer.AdamWRecipe"
    lr: float = 1.0e-4
    betas: list[float] = MISSING
    eps: float = 1.0e-8
    weight_decay: float = 1.0e-6
    denoiser_weight_decay: float = MISSING
    lr_warmup_steps: int = MISSING
    fused: bool = True
