"""Transformer denoiser: action tokens attend causally to each other, to a diffusion-step token
and to the observation tokens."""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from diffusion_framework.model.unet1d import SinusoidalEmbedding, timestep_tensor


def attend(attn: nn.MultiheadAttention, query: torch.Tensor, source: torch.Tensor, allowed: torch.Tensor,
           dropout_p: float) -> torch.Tensor:
    """`attn(query, source, source)` with `allowed` (T, S; True = may attend) computed directly with
    scaled_dot_product_attention: the same parameters, without nn.MultiheadAttention's per-call checks."""
    d, heads = attn.embed_dim, attn.num_heads
    w, b = attn.in_proj_weight, attn.in_proj_bias
    if query is source:
        q, k, v = F.linear(query, w, b).chunk(3, dim=-1)
    else:
        q = F.linear(query, w[:d], b[:d])
        k, v = F.linear(source, w[d:], b[d:]).chunk(2, dim=-1)
    batch, t, s = query.shape[0], query.shape[1], source.shape[1]
    q = q.view(batch, t, heads, d // heads).transpose(1, 2)
    k = k.view(batch, s, heads, d // heads).transpose(1, 2)
    v = v.view(batch, s, heads, d // heads).transpose(1, 2)
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed, dropout_p=dropout_p)
    return attn.out_proj(out.transpose(1, 2).reshape(batch, t, d))


class DecoderLayer(nn.TransformerDecoderLayer):
    """A pre-norm decoder layer (nn.TransformerDecoderLayer's parameters and state dict, GELU) whose
    forward calls `attend`: at batch 1 on a CPU, half the time of the library's layer per step."""

    def forward(self, x: torch.Tensor, memory: torch.Tensor, self_allowed: torch.Tensor,
                memory_allowed: torch.Tensor) -> torch.Tensor:
        p = self.self_attn.dropout if self.training else 0.0
        h = self.norm1(x)
        x = x + self.dropout1(attend(self.self_attn, h, h, self_allowed, p))
        x = x + self.dropout2(attend(self.multihead_attn, self.norm2(x), memory, memory_allowed, p))
        return x + self.dropout3(self.linear2(self.dropout(self.activation(self.linear1(self.norm3(x))))))


class Decoder(nn.Module):
    """`n_layers` DecoderLayers (state-dict keys `layers.<i>.*`, as nn.TransformerDecoder's)."""

    def __init__(self, width: int, n_heads: int, n_layers: int, p_drop_attn: float):
        super().__init__()
        self.layers = nn.ModuleList(
            DecoderLayer(width, n_heads, 4 * width, p_drop_attn, "gelu", batch_first=True, norm_first=True)
            for _ in range(n_layers))

    def forward(self, x: torch.Tensor, memory: torch.Tensor, self_allowed: torch.Tensor,
                memory_allowed: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, memory, self_allowed, memory_allowed)
        return x


@dataclass
class TransformerDenoiserConfig:
    """denoiser=transformer (conf/denoiser/transformer.yaml): a `TransformerDenoiser`'s arguments, less the
    `input_dim`, `cond_dim`, `horizon` and `n_obs_steps` the policy adds (`_partial_`). `width` must divide
    by `n_heads`; `n_cond_layers`: 0, an MLP over the condition tokens, >0 a transformer encoder;
    `causal`: action tokens attend causally."""

    _target_: str = "diffusion_framework.model.transformer.TransformerDenoiser"
    _partial_: bool = True
    n_layers: int = 8
    n_heads: int = 4
    width: int = 256
    n_cond_layers: int = 0
    p_drop_emb: float = 0.0
    p_drop_attn: float = 0.3
    causal: bool = True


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
        self.decoder = Decoder(width, n_heads, n_layers, p_drop_attn)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, input_dim)
        t = torch.arange(horizon)[:, None]
        s = torch.arange(1 + n_obs_steps)[None, :]
        if causal:  # True = may attend
            self_allowed = torch.arange(horizon)[None, :] <= t
            memory_allowed = (s - 1) <= t  # step token (s=0) always visible; obs s-1 visible if <= t
        else:
            self_allowed = torch.ones(horizon, horizon, dtype=torch.bool)
            memory_allowed = torch.ones(horizon, 1 + n_obs_steps, dtype=torch.bool)
        self.register_buffer("self_allowed", self_allowed, persistent=False)
        self.register_buffer("memory_allowed", memory_allowed, persistent=False)
        nn.init.normal_(self.action_pos, std=0.02)
        nn.init.normal_(self.cond_pos, std=0.02)

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, Da), timestep scalar or (B,), cond (B, To, Dc) -> (B, T, Da)."""
        return self.denoise(sample, timestep, self.prepare_condition(cond))

    def prepare_condition(self, cond: torch.Tensor) -> torch.Tensor:
        """cond (B, To, Dc) -> the observation tokens (B, To, width), which do not depend on the
        diffusion step: sampling computes them once per chunk and calls `denoise` with them."""
        if cond.shape[1] != self.n_obs_steps:
            raise ValueError(f"transformer built for n_obs_steps={self.n_obs_steps}; got cond {tuple(cond.shape)}")
        return self.cond_proj(cond)

    def denoise(self, sample: torch.Tensor, timestep: torch.Tensor | int, obs_tokens: torch.Tensor) -> torch.Tensor:
        """`forward` with the observation tokens from `prepare_condition`; the same result."""
        b, horizon = sample.shape[:2]
        if horizon != self.horizon:
            raise ValueError(f"transformer built for horizon={self.horizon}; got sample {tuple(sample.shape)}")
        t = timestep_tensor(timestep, b, sample.device)
        tokens = torch.cat([self.step_embed(t)[:, None, :], obs_tokens], dim=1)
        memory = self.cond_encoder(self.drop(tokens + self.cond_pos))
        x = self.drop(self.input_proj(sample) + self.action_pos)
        x = self.decoder(x, memory, self.self_allowed, self.memory_allowed)
        return self.head(self.norm(x))
