"""1-D temporal UNet denoiser with FiLM conditioning on the diffusion step and the observations.

Its convolutions are computed as matrix products over unfolded windows (`WindowConv1d`, the same
parameters as `nn.Conv1d`), and the observations' share of every FiLM layer is computed once per
chunk (`prepare_condition`) rather than once per sampling step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List

import torch
import torch.nn.functional as F
from torch import nn


class SinusoidalEmbedding(nn.Module):
    """Diffusion step k -> (B, dim) sinusoidal features."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2:
            raise ValueError(f"sinusoidal embedding dim must be even, got {dim}")
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / (half - 1))
        angles = t.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def timestep_tensor(timestep: torch.Tensor | int, batch: int, device: torch.device) -> torch.Tensor:
    """Scalar or (B,) diffusion step -> (B,) long tensor on `device`."""
    t = torch.as_tensor(timestep, device=device)
    if t.ndim == 0:
        t = t[None]
    return t.expand(batch)


class WindowConv1d(nn.Conv1d):
    """`nn.Conv1d` (same parameters and state dict) computed, where the weight outweighs the input,
    as one matrix product of the unfolded input windows with the flattened kernel. On a CPU that is
    up to 1.9x faster than PyTorch's conv1d, whose backward and batch-1 forward take slow paths;
    with more output rows (batch x length) than output channels conv1d wins, so it is used there
    (bench/denoiser.py)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if self.groups != 1 or self.dilation != (1,) or self.padding_mode != "zeros" or isinstance(self.padding, str):
            raise ValueError("WindowConv1d supports groups=1, dilation=1 and numeric zero padding only")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        (k,), (stride,), (pad,) = self.kernel_size, self.stride, self.padding
        b, c, length = x.shape[0], x.shape[1], (x.shape[2] + 2 * pad - k) // stride + 1
        if b * length > self.out_channels:
            return super().forward(x)
        windows = F.pad(x, (pad, pad)).unfold(2, k, stride)  # (B, C, L_out, k)
        rows = windows.transpose(1, 2).reshape(b * length, c * k)
        weight = self.weight.reshape(self.out_channels, c * k).t()
        y = rows @ weight if self.bias is None else torch.addmm(self.bias, rows, weight)
        return y.view(b, length, self.out_channels).transpose(1, 2)


class ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__(
            WindowConv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )


class FiLMResBlock(nn.Module):
    """Two conv blocks; the condition predicts a per-channel scale and bias between them.

    The condition is [diffusion-step embedding, observation features]. Its FiLM layer is linear
    after the Mish, so it splits into a step term and an observation term (`step_film`,
    `obs_film`); sampling computes the observation term once for all the steps of a chunk.
    """

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int, step_dim: int):
        super().__init__()
        self.block1 = ConvBlock(c_in, c_out, kernel_size, n_groups)
        self.block2 = ConvBlock(c_out, c_out, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = WindowConv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.step_dim = step_dim

    def step_film(self, step: torch.Tensor) -> torch.Tensor:
        """(B | 1, step_dim) step embedding -> its share of the FiLM parameters (B | 1, 2 * c_out)."""
        return F.linear(self.film[0](step), self.film[1].weight[:, : self.step_dim])

    def obs_film(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, cond_dim - step_dim) flattened observation features -> their share, bias included."""
        return F.linear(self.film[0](obs), self.film[1].weight[:, self.step_dim :], self.film[1].bias)

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """x (B, c_in, T), film (B | 1, 2 * c_out) FiLM parameters -> (B, c_out, T)."""
        scale, bias = film.unsqueeze(-1).chunk(2, dim=1)
        h = self.block1(x) * (1 + scale) + bias
        return self.block2(h) + self.skip(x)


@dataclass
class ConditionalUnet1DConfig:
    """denoiser=unet (conf/denoiser/unet.yaml): a `ConditionalUnet1D`'s arguments, less the `input_dim`,
    `cond_dim`, `horizon` and `n_obs_steps` the policy adds (`_partial_`). `down_dims`: the channels of
    each level (the horizon must divide by 2**(levels-1)); `n_groups`: GroupNorm groups (dividing each)."""

    _target_: str = "diffusion_framework.model.unet1d.ConditionalUnet1D"
    _partial_: bool = True
    down_dims: List[int] = field(default_factory=lambda: [256, 512, 1024])
    step_embed_dim: int = 128
    kernel_size: int = 5
    n_groups: int = 8


class ConditionalUnet1D(nn.Module):
    """Denoiser over an action trajectory (B, T, action_dim), conditioned globally.

    The condition is the diffusion-step embedding concatenated with the flattened observation
    features (B, n_obs_steps * cond_dim); it modulates every residual block through FiLM.
    """

    def __init__(
        self,
        input_dim: int,
        cond_dim: int,
        horizon: int,
        n_obs_steps: int,
        down_dims: tuple[int, ...] = (256, 512, 1024),
        step_embed_dim: int = 128,
        kernel_size: int = 5,
        n_groups: int = 8,
    ):
        super().__init__()
        down_dims = [int(d) for d in down_dims]
        factor = 2 ** (len(down_dims) - 1)
        if horizon % factor:
            raise ValueError(
                f"horizon={horizon} must be divisible by 2**(len(down_dims)-1)={factor} for the UNet"
            )
        bad = [d for d in down_dims if d % n_groups]
        if bad:
            raise ValueError(f"denoiser.down_dims {bad} not divisible by n_groups={n_groups}")
        self.step_embed = nn.Sequential(
            SinusoidalEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        global_dim = step_embed_dim + n_obs_steps * cond_dim
        dims = [input_dim] + down_dims

        def block(c_in: int, c_out: int) -> FiLMResBlock:
            return FiLMResBlock(c_in, c_out, global_dim, kernel_size, n_groups, step_embed_dim)

        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(down_dims) - 1
            resample = nn.Identity() if last else WindowConv1d(c_out, c_out, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(c_in, c_out), block(c_out, c_out), resample]))
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        for c_out, c_in in reversed(list(zip(down_dims[:-1], down_dims[1:]))):
            self.up.append(
                nn.ModuleList(
                    [block(2 * c_in, c_out), block(c_out, c_out), nn.ConvTranspose1d(c_out, c_out, 4, 2, 1)]
                )
            )
        # The deepest level is not downsampled, so the first up block runs at its resolution
        # and the last one brings the trajectory back to `horizon`.
        self.final = nn.Sequential(ConvBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                   WindowConv1d(down_dims[0], input_dim, 1))

    def blocks(self) -> list[FiLMResBlock]:
        """The residual blocks in the order they run."""
        down = [b for level in self.down for b in level[:2]]
        up = [b for level in self.up for b in level[:2]]
        return down + list(self.mid) + up

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, Da), timestep scalar or (B,), cond (B, To, Dc) -> (B, T, Da). Training's path:
        each block's FiLM layer sees [step embedding, observations] in one product."""
        b = sample.shape[0]
        g = torch.cat([self.step_embed(timestep_tensor(timestep, b, sample.device)), cond.reshape(b, -1)], dim=-1)
        return self._run(sample, [block.film(g) for block in self.blocks()])

    def prepare_condition(self, cond: torch.Tensor) -> list[torch.Tensor]:
        """cond (B, To, Dc) -> the observations' FiLM term of every block. It does not depend on the
        diffusion step, so sampling computes it once per chunk and calls `denoise` with it."""
        obs = cond.reshape(cond.shape[0], -1)
        return [block.obs_film(obs) for block in self.blocks()]

    def denoise(self, sample: torch.Tensor, timestep: torch.Tensor | int, condition: list[torch.Tensor]) -> torch.Tensor:
        """`forward` with the observations' FiLM terms from `prepare_condition`; the same result."""
        step = self.step_embed(torch.as_tensor(timestep, device=sample.device).reshape(-1))  # (B | 1, dim)
        return self._run(sample, [block.step_film(step) + obs for block, obs in zip(self.blocks(), condition)])

    def _run(self, sample: torch.Tensor, films: list[torch.Tensor]) -> torch.Tensor:
        """The UNet over (B, T, Da) with every block's FiLM parameters given, in `blocks()` order."""
        films = iter(films)
        x = sample.transpose(1, 2)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, next(films)), next(films))
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, next(films))
        for (block1, block2, upsample), skip in zip(self.up, reversed(skips[1:])):
            x = block2(block1(torch.cat([x, skip], dim=1), next(films)), next(films))
            x = upsample(x)
        return self.final(x).transpose(1, 2)
