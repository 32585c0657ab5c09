"""1-D temporal UNet denoiser with FiLM conditioning on the diffusion step and the observations."""
from __future__ import annotations

import math

import torch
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


class ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )


class FiLMResBlock(nn.Module):
    """Two conv blocks; the condition predicts a per-channel scale and bias between them."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = ConvBlock(c_in, c_out, kernel_size, n_groups)
        self.block2 = ConvBlock(c_out, c_out, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block1(x) * (1 + scale) + bias
        return self.block2(h) + self.skip(x)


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
            return FiLMResBlock(c_in, c_out, global_dim, kernel_size, n_groups)

        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(down_dims) - 1
            resample = nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)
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
                                   nn.Conv1d(down_dims[0], input_dim, 1))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, Da), timestep scalar or (B,), cond (B, To, Dc) -> (B, T, Da)."""
        b = sample.shape[0]
        t = timestep_tensor(timestep, b, sample.device)
        g = torch.cat([self.step_embed(t), cond.reshape(b, -1)], dim=-1)
        x = sample.transpose(1, 2)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, g), g)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, g)
        for (block1, block2, upsample), skip in zip(self.up, reversed(skips[1:])):
            x = block2(block1(torch.cat([x, skip], dim=1), g), g)
            x = upsample(x)
        return self.final(x).transpose(1, 2)
