"""Transformer denoiser: action tokens attend causally to each other, to a diffusion-step token
and to the observation tokens."""
from __future__ import annotations

import torch
from torch import nn

from diffusion_framework.model.unet1d import SinusoidalEmbedding, timestep_tensor


class TransformerDenoiser(nn.Module):
    """Decoder-only over actions with cross-attention to [step token, obs tokens].

    Action token t sees action tokens <= t, the step token, and observation tokens s <= t
    (causal in time: an action never looks at observations from its future).
    """

    def __init__(
        self,
        input_dim: int,
        cond_dim: int,
        horizon: int,
        n_obs_steps: int,
        n_layers: int = 8,
        n_heads: int = 4,
        width: int = 256,
        n_cond_layers: int = 0,
        p_drop_emb: float = 0.0,
        p_drop_attn: float = 0.3,
        causal: bool = True,
    ):
        super().__init__()
        if width % n_heads:
            raise ValueError(f"denoiser.width={width} must be divisible by denoiser.n_heads={n_heads}")
        self.horizon = horizon
        self.n_obs_steps = n_obs_steps
        self.input_proj = nn.Linear(input_dim, width)
        self.action_pos = nn.Parameter(torch.zeros(1, horizon, width))
        self.step_embed = SinusoidalEmbedding(width)
        self.cond_proj = nn.Linear(cond_dim, width)
        self.cond_pos = nn.Parameter(torch.zeros(1, 1 + n_obs_steps, width))
        self.drop = nn.Dropout(p_drop_emb)
        if n_cond_layers > 0:
            layer = nn.TransformerEncoderLayer(width, n_heads, 4 * width, p_drop_attn, "gelu",
                                               batch_first=True, norm_first=True)
            self.cond_encoder: nn.Module = nn.TransformerEncoder(layer, n_cond_layers, enable_nested_tensor=False)
        else:
            self.cond_encoder = nn.Sequential(nn.Linear(width, 4 * width), nn.Mish(), nn.Linear(4 * width, width))
        layer = nn.TransformerDecoderLayer(width, n_heads, 4 * width, p_drop_attn, "gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, n_layers)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, input_dim)
        t = torch.arange(horizon)[:, None]
        s = torch.arange(1 + n_obs_steps)[None, :]
        if causal:
            self_mask = torch.arange(horizon)[None, :] > t  # True = blocked
            memory_mask = (s - 1) > t  # step token (s=0) always visible; obs s-1 visible if <= t
        else:
            self_mask = torch.zeros(horizon, horizon, dtype=torch.bool)
            memory_mask = torch.zeros(horizon, 1 + n_obs_steps, dtype=torch.bool)
        self.register_buffer("self_mask", self_mask, persistent=False)
        self.register_buffer("memory_mask", memory_mask, persistent=False)
        nn.init.normal_(self.action_pos, std=0.02)
        nn.init.normal_(self.cond_pos, std=0.02)

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, Da), timestep scalar or (B,), cond (B, To, Dc) -> (B, T, Da)."""
        b, horizon = sample.shape[:2]
        if horizon != self.horizon or cond.shape[1] != self.n_obs_steps:
            raise ValueError(
                f"transformer built for horizon={self.horizon}, n_obs_steps={self.n_obs_steps}; got "
                f"sample {tuple(sample.shape)}, cond {tuple(cond.shape)}"
            )
        t = timestep_tensor(timestep, b, sample.device)
        tokens = torch.cat([self.step_embed(t)[:, None, :], self.cond_proj(cond)], dim=1)
        memory = self.cond_encoder(self.drop(tokens + self.cond_pos))
        x = self.drop(self.input_proj(sample) + self.action_pos)
        x = self.decoder(x, memory, tgt_mask=self.self_mask, memory_mask=self.memory_mask)
        return self.head(self.norm(x))
