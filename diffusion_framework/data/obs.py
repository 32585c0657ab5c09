"""Raw buffer-style observations -> the policy's observation dict (the one place this happens).

Both the training dataset and the evaluation loop call `raw_obs_to_policy_obs`, so images
and state are converted identically at train and test time.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np


class ObsSpecError(ValueError):
    """Raw observations do not match the task's shape_meta."""


def check_obs_keys(present: Iterable[str], needed: Iterable[str], source: str) -> None:
    """The one check that observations have the keys shape_meta needs (a buffer's, an env's, a batch's):
    an ObsSpecError naming `source` (a file, or what handed them over), each missing key and those there."""
    present = set(present)
    missing = [k for k in needed if k not in present]
    if missing:
        raise ObsSpecError(f"{source} lacks key(s) {missing} that shape_meta needs; it has {sorted(present)}")


def obs_specs(shape_meta: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Normalised view of `shape_meta.obs`: name -> {"type", "keys", "shape" or None}."""
    try:
        obs = shape_meta["obs"]
    except (KeyError, TypeError) as exc:
        raise ObsSpecError(f"shape_meta needs an 'obs' mapping, got {shape_meta!r}") from exc
    specs = {}
    for name, spec in obs.items():
        kind = spec.get("type")
        if kind not in ("rgb", "low_dim"):
            raise ObsSpecError(f"shape_meta.obs.{name}.type must be 'rgb' or 'low_dim', got {kind!r}")
        keys = list(spec.get("keys", [name])) if kind == "low_dim" else [name]
        shape = spec.get("shape")
        specs[str(name)] = {"type": kind, "keys": [str(k) for k in keys],
                            "shape": tuple(int(s) for s in shape) if shape is not None else None}
    return specs


def raw_obs_to_policy_obs(raw: Mapping[str, np.ndarray], shape_meta: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Convert raw arrays with any leading dims (..., To, ...) into policy inputs.

    rgb:     raw[name] uint8 (..., H, W, 3)  -> float32 (..., 3, H, W) in [0, 1], C-contiguous
    low_dim: raw[k] for k in keys, concatenated on the last axis -> float32 (..., D)
    """
    return convert_raw_obs(raw, obs_specs(shape_meta))


def convert_raw_obs(raw: Mapping[str, np.ndarray], specs: Mapping[str, dict[str, Any]],
                    image_dtype: str = "float32") -> dict[str, np.ndarray]:
    """`raw_obs_to_policy_obs` with the shape_meta already parsed by `obs_specs`.

    image_dtype="uint8" keeps images as uint8 (..., 3, H, W) in 0..255 (a quarter of the bytes
    to move between processes); `images_to_float` finishes the conversion on the consumer side.
    """
    check_obs_keys(raw, [k for spec in specs.values() for k in spec["keys"]], "the raw observation")
    out = {}
    for name, spec in specs.items():
        if spec["type"] == "rgb":
            img = np.asarray(raw[name])
            if img.dtype != np.uint8 or img.ndim < 3 or img.shape[-1] != 3:
                raise ObsSpecError(f"'{name}' must be uint8 (..., H, W, 3), got {img.dtype} {img.shape}")
            # transpose the (4x smaller) uint8 data, then one contiguous pass to float
            value = np.ascontiguousarray(np.moveaxis(img, -1, -3))
            if image_dtype == "float32":
                value = images_to_float(value)
        else:
            value = np.concatenate([np.asarray(raw[k], dtype=np.float32) for k in spec["keys"]], axis=-1)
        expected = spec["shape"]
        if expected is not None and tuple(value.shape[-len(expected):]) != expected:
            raise ObsSpecError(f"observation '{name}' has shape {value.shape[-len(expected):]} per step, "
                               f"shape_meta expects {expected}")
        out[name] = value
    return out


def images_to_float(images: Any) -> Any:
    """uint8 (..., 3, H, W) -> float32 in [0, 1], for numpy arrays or torch tensors (any device)."""
    if isinstance(images, np.ndarray):
        out = images.astype(np.float32)
        out /= np.float32(255)
        return out
    import torch  # only torch callers get here; collectors import this module without torch

    return images.to(dtype=torch.float32).div_(255)
