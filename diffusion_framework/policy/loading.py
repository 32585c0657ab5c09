"""Policy files: a trained policy's config and eval weights (safetensors), and rebuilding the policy.

Beside every checkpoint `checkpoints/epoch=0050.ckpt` training writes `checkpoints/epoch=0050.safetensors`:
the EMA weights (the model's where the run kept no EMA), with the resolved training config as JSON
(metadata "config") and which weights they are (metadata "weights": "ema_model" or "model").

A policy file may come from someone else: it is data. Its config is plain JSON (an interpolation
`${...}` in it is refused), the policy is built by `make_policy` from our own classes only, and the
encoder's `pretrained_path` is never followed (the weights are the trained ones).
"""
from __future__ import annotations

import json
import os
from typing import Any, BinaryIO

import torch
from omegaconf import DictConfig, OmegaConf
from safetensors import SafetensorError, safe_open
from safetensors.torch import save

from diffusion_framework.common.atomic import write_atomically
from diffusion_framework.common.checkpoint import CheckpointError, load_checkpoint, unreadable
from diffusion_framework.common.manifest import policy_file_path
from diffusion_framework.policy.diffusion_policy import DiffusionPolicy
from diffusion_framework.policy.parts import PolicyConfigError, make_policy


def write_policy_file(path: str, policy: torch.nn.Module, config: dict[str, Any], weights: str) -> str:
    """Write `policy`'s state dict and `config` (JSON) to `path`, atomically; `weights` says which they are."""
    state = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    data = save(state, metadata={"config": json.dumps(config), "weights": weights})
    return write_atomically(path, data)


def _safetensors_trouble(f: BinaryIO, size: int) -> str:
    """Why safetensors cannot read a policy file: not a safetensors file, or cut short."""
    head = f.read(8)
    n = int.from_bytes(head, "little")
    try:
        entries = json.loads(f.read(n)) if len(head) == 8 and n <= size - 8 else None
    except ValueError:
        entries = None
    if not isinstance(entries, dict):
        return f"it is not a safetensors file (an 8-byte header length, then a JSON header); its first bytes are {head!r}"
    end = 8 + n + max((v["data_offsets"][1] for v in entries.values() if isinstance(v, dict) and "data_offsets" in v),
                      default=0)
    if end > size:
        return f"it looks truncated: {size} of the {end} bytes its header lists (copied or killed while being written?)"
    return f"its {size} bytes are a safetensors file that cannot be read"


def _read(path: str, tensors: bool) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """-> (metadata, tensors or {}) of policy file `path`, with a clear error if it cannot be read."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"policy file {path!r} does not exist (runs trained before policy files were "
                                "written have none: retrain, or evaluate them with the code they were trained with)")
    try:
        with safe_open(path, framework="pt") as f:
            metadata = f.metadata() or {}
            state = {k: f.get_tensor(k) for k in f.keys()} if tensors else {}
    except (SafetensorError, OSError, ValueError) as err:
        raise unreadable("policy file", path, err, _safetensors_trouble) from err
    missing = [k for k in ("config", "weights") if k not in metadata]
    if missing:
        raise CheckpointError(f"policy file {path!r} lacks metadata {missing}; has {sorted(metadata)}")
    return metadata, state


def _refuse_interpolations(value: Any, path: str, key: str = "config") -> None:
    """A stored config is resolved when written: a `${...}` in one is foreign, and refused by key."""
    if isinstance(value, str) and "${" in value:
        raise PolicyConfigError(f"{path}: {key}={value!r} is an interpolation; a policy file's config holds "
                                "plain values only")
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, v in items:
        _refuse_interpolations(v, path, f"{key}.{k}")


def _stored_config(metadata: dict[str, str], path: str) -> dict[str, Any]:
    """The plain config in a policy file's metadata, checked to be a JSON object without interpolations."""
    try:
        config = json.loads(metadata["config"])
    except ValueError as err:
        raise CheckpointError(f"policy file {path!r}: its metadata 'config' is not JSON ({err})") from err
    if not isinstance(config, dict) or not isinstance(config.get("policy"), dict):
        raise PolicyConfigError(f"policy file {path!r}: its config has no 'policy' mapping")
    _refuse_interpolations(config, path)
    return config


def read_policy_config(path: str) -> DictConfig:
    """The training config stored in policy file `path` (its header only; no weights are read)."""
    return OmegaConf.create(_stored_config(_read(path, tensors=False)[0], path))


def build_policy(config: dict[str, Any], state: dict[str, torch.Tensor],
                 device: str | torch.device, source: str = "config") -> tuple[DiffusionPolicy, DictConfig]:
    """-> (the policy plain `config` describes, with weights `state`, in eval mode on `device`, the config);
    `source` names the file both came from in errors."""
    policy_cfg = dict(config["policy"])
    policy_cfg["encoder"] = {**policy_cfg.get("encoder", {}), "pretrained_path": None}  # the weights are the trained ones
    policy = make_policy(policy_cfg, where=f"{source}: policy")
    policy.load_state_dict(state)
    return policy.to(device).eval(), OmegaConf.create(config)


def load_policy(ckpt_path: str, use_ema: bool = True,
                device: str | torch.device = "cpu") -> tuple[DiffusionPolicy, DictConfig]:
    """-> (policy in eval mode on `device`, the run's config) of checkpoint `ckpt_path`.

    The weights of its policy file (EMA ones where the run kept an EMA; no pickle is read), or with
    use_ema=False the raw model weights, which only the full checkpoint holds.
    """
    if not use_ema:
        payload = load_checkpoint(ckpt_path)
        _refuse_interpolations(payload["cfg"], ckpt_path)
        return build_policy(payload["cfg"], payload["model"], device, ckpt_path)
    path = policy_file_path(ckpt_path)
    metadata, state = _read(path, tensors=True)
    return build_policy(_stored_config(metadata, path), state, device, path)
