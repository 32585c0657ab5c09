"""Per-key affine normalisation y = x * scale + offset, kept in a module's state_dict.

Fit it on the training episodes only (`EpisodeDataset.low_dim_windows()`, which the workspace
uses, or `get_all_actions()` / `get_all_states()` return exactly those), store it inside the
policy, and a checkpoint brings it back.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

MODES = ("limits", "gaussian", "identity")


class KeyNormalizer(nn.Module):
    """Affine map of the last dimension for one key, with the statistics it was fitted on."""

    def __init__(self, dim: int, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        for name in ("scale", "offset", "input_min", "input_max", "input_mean", "input_std"):
            self.register_buffer(name, torch.zeros(dim, dtype=dtype))
        self.scale.fill_(1.0)

    @property
    def dim(self) -> int:
        return self.scale.shape[0]

    def _check(self, x: torch.Tensor) -> None:
        if x.shape[-1:] != (self.dim,):
            raise ValueError(f"normalizer expects (..., {self.dim}), got {tuple(x.shape)}")

    def normalize(self, x: Any) -> Any:
        t, was_np = _as_tensor(x)
        self._check(t)
        out = t * self.scale.to(t) + self.offset.to(t)
        return out.numpy() if was_np else out

    def unnormalize(self, x: Any) -> Any:
        t, was_np = _as_tensor(x)
        self._check(t)
        out = (t - self.offset.to(t)) / self.scale.to(t)
        return out.numpy() if was_np else out

    def pass_through(self, dims: slice) -> None:
        """Leave the dimensions `dims` as they are (scale 1, offset 0), e.g. components already in [-1, 1]."""
        self.scale[dims] = 1.0
        self.offset[dims] = 0.0

    def stats(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, f"input_{k}").cpu().numpy() for k in ("min", "max", "mean", "std")}


class LinearNormalizer(nn.Module):
    """Holds one `KeyNormalizer` per key; `normalize(dict)` / `unnormalize(dict)` map all of them.

    Keys it was not fitted on are an error (use mode "identity" to pass a key through).
    `load_state_dict` rebuilds the keys of a saved normalizer, so an empty one can load it.
    """

    def __init__(self) -> None:
        super().__init__()
        self.params = nn.ModuleDict()

    def fit(self, data: Mapping[str, Any], mode: str | Mapping[str, str] = "limits", output_min: float = -1.0,
            output_max: float = 1.0, range_eps: float = 1e-4) -> LinearNormalizer:
        """Fit each key on (..., D) data: "limits" maps [min, max] to [output_min, output_max],
        "gaussian" to zero mean / unit std, "identity" leaves it. Constant dimensions
        (range or std < range_eps) are only centred. Returns self."""
        for key, value in data.items():
            key_mode = mode if isinstance(mode, str) else mode.get(key, "limits")
            if key_mode not in MODES:
                raise ValueError(f"normalizer mode for {key!r} must be one of {MODES}, got {key_mode!r}")
            if "." in key or not key:
                raise ValueError(f"normalizer key {key!r} must be non-empty and contain no '.'")
            x = _as_tensor(value)[0].detach().to(torch.float64)
            if x.ndim == 0 or x.numel() == 0:
                raise ValueError(f"cannot fit normalizer key {key!r} on empty data {tuple(x.shape)}")
            x = x.reshape(-1, x.shape[-1])
            if not torch.isfinite(x).all():
                raise ValueError(f"cannot fit normalizer key {key!r}: data contains NaN/inf")
            self.params[key] = _fit_key(x, key_mode, output_min, output_max, range_eps)
        return self

    def __getitem__(self, key: str) -> KeyNormalizer:
        if key not in self.params:
            raise KeyError(f"normalizer has no key {key!r}; fitted keys: {list(self.params)}")
        return self.params[key]

    def __contains__(self, key: str) -> bool:
        return key in self.params

    def keys(self) -> list[str]:
        return list(self.params)

    def normalize(self, data: Mapping[str, Any]) -> dict[str, Any]:
        return {k: self[k].normalize(v) for k, v in data.items()}

    def unnormalize(self, data: Mapping[str, Any]) -> dict[str, Any]:
        return {k: self[k].unnormalize(v) for k, v in data.items()}

    def _load_from_state_dict(self, state_dict: Mapping[str, torch.Tensor], prefix: str, *args: Any) -> None:
        # create the KeyNormalizer children a saved state needs before torch loads into them
        lead = prefix + "params."
        for name, value in state_dict.items():
            if name.startswith(lead) and name.endswith(".scale"):
                key = name[len(lead):-len(".scale")]
                if key not in self.params or self.params[key].dim != value.shape[0]:
                    self.params[key] = KeyNormalizer(value.shape[0], value.dtype)
        super()._load_from_state_dict(state_dict, prefix, *args)


def _fit_key(x: torch.Tensor, mode: str, output_min: float, output_max: float, eps: float) -> KeyNormalizer:
    kn = KeyNormalizer(x.shape[-1])
    lo, hi, mean, std = x.min(0).values, x.max(0).values, x.mean(0), x.std(0, unbiased=False)
    if mode == "limits":
        span = hi - lo
        flat = span < eps
        scale = (output_max - output_min) / torch.where(flat, torch.ones_like(span), span)
        offset = output_min - scale * lo
        scale = torch.where(flat, torch.ones_like(scale), scale)
        offset = torch.where(flat, (output_max + output_min) / 2 - mean, offset)
    elif mode == "gaussian":
        flat = std < eps
        scale = torch.where(flat, torch.ones_like(std), 1 / std)
        offset = -mean * scale
    else:
        scale, offset = torch.ones_like(mean), torch.zeros_like(mean)
    for name, value in (("scale", scale), ("offset", offset), ("input_min", lo), ("input_max", hi),
                        ("input_mean", mean), ("input_std", std)):
        getattr(kn, name).copy_(value.to(torch.float32))
    return kn


def _as_tensor(x: Any) -> tuple[torch.Tensor, bool]:
    if isinstance(x, torch.Tensor):
        return x, False
    return torch.from_numpy(np.asarray(x, dtype=np.float32)), True
