"""Building a DiffusionPolicy from its config: the one way, for training and for policy files alike.

A policy config (train.yaml's `policy:` block, or the one stored in a policy file) names its parts by
`_target_`, but it is data, never code: only the classes in `PARTS` may be named, each takes only the
arguments its constructor declares, with values of the declared types (numbers, strings, booleans,
null, lists and mappings of them). The classes are called here directly; nothing goes through
`hydra.utils.instantiate`. Anything else is refused by its key (`PolicyConfigError`).
"""
from __future__ import annotations

import collections.abc
import functools
import inspect
import types
import typing
from typing import Any, Mapping

from diffusers import DDPMScheduler
from omegaconf import DictConfig, OmegaConf

from diffusion_framework.model.encoders import ObsEncoder
from diffusion_framework.model.transformer import TransformerDenoiser
from diffusion_framework.model.unet1d import ConditionalUnet1D
from diffusion_framework.policy.diffusion_policy import DiffusionPolicy

POLICY_TARGET = "diffusion_framework.policy.diffusion_policy.DiffusionPolicy"
PARTS: dict[str, dict[str, type]] = {  # policy key -> the `_target_` names it may hold -> their classes
    "encoder": {"diffusion_framework.model.encoders.ObsEncoder": ObsEncoder},
    "denoiser": {"diffusion_framework.model.unet1d.ConditionalUnet1D": ConditionalUnet1D,
                 "diffusion_framework.model.transformer.TransformerDenoiser": TransformerDenoiser},
    "noise_scheduler": {"diffusers.DDPMScheduler": DDPMScheduler},
}
PASSED_BY_POLICY = {  # arguments DiffusionPolicy gives a partial part itself
    "encoder": {"shape_meta", "image_size"},
    "denoiser": {"input_dim", "cond_dim", "horizon", "n_obs_steps"},
    "noise_scheduler": set(),
}
PARTIAL = {"encoder": True, "denoiser": True, "noise_scheduler": False}


class PolicyConfigError(ValueError):
    """A policy config that names something we do not build, or a value of the wrong type."""


def _conforms(value: Any, hint: Any) -> bool:
    """Whether plain `value` (JSON-like) fits type hint `hint`; a hint this cannot read accepts nothing."""
    if hint is Any:
        return True
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(value, a) for a in args)
    if origin is typing.Literal:
        return any(type(value) is type(a) and value == a for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if (origin or hint) in (tuple, list, collections.abc.Sequence):
        if not isinstance(value, (list, tuple)):
            return False
        if origin is tuple and args and args[-1] is not Ellipsis:
            return len(value) == len(args) and all(_conforms(v, a) for v, a in zip(value, args))
        return all(_conforms(v, args[0]) for v in value) if args else True
    if (origin or hint) in (dict, Mapping, collections.abc.Mapping):
        return isinstance(value, dict) and all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def _plain(value: Any) -> bool:
    """JSON data: None, bool, number, str, or lists and str-keyed mappings of them."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    return isinstance(value, dict) and all(isinstance(k, str) and _plain(v) for k, v in value.items())


def _arguments(cls: type, given: Mapping[str, Any], where: str, skip: set[str]) -> dict[str, Any]:
    """`given` checked against `cls`'s constructor: known names (not those in `skip`), declared types."""
    params = {n: p for n, p in inspect.signature(cls.__init__).parameters.items()
              if n != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and n not in skip}
    unknown = sorted(set(given) - set(params))
    if unknown:
        raise PolicyConfigError(f"{where}: unknown keys {unknown} for {cls.__name__}; expected some of {sorted(params)}")
    hints = typing.get_type_hints(cls.__init__)
    for name, value in given.items():
        hint = hints.get(name, Any)
        if not _plain(value) or not _conforms(value, hint):
            raise PolicyConfigError(f"{where}.{name}={value!r}: expected {_describe(hint)}")
    return dict(given)


def _describe(hint: Any) -> str:
    return getattr(hint, "__name__", None) if isinstance(hint, type) else str(hint).replace("typing.", "")


def _part(key: str, cfg: Any, where: str) -> Any:
    """The part under policy key `key`: its class called on (partially, where the policy adds the rest)
    the checked arguments of `cfg`."""
    if not isinstance(cfg, Mapping):
        raise PolicyConfigError(f"{where}: expected a mapping with a _target_, got {cfg!r}")
    target = cfg.get("_target_")
    if target not in PARTS[key]:
        raise PolicyConfigError(f"{where}._target_={target!r}: expected one of {sorted(PARTS[key])}")
    partial = cfg.get("_partial_", False)
    if partial is not PARTIAL[key]:
        raise PolicyConfigError(f"{where}._partial_={partial!r}: expected {PARTIAL[key]}")
    cls = PARTS[key][target]
    kwargs = _arguments(cls, {k: v for k, v in cfg.items() if k not in ("_target_", "_partial_")}, where,
                        PASSED_BY_POLICY[key])
    return functools.partial(cls, **kwargs) if partial else cls(**kwargs)


def make_policy(cfg: Mapping[str, Any] | DictConfig, where: str = "policy") -> DiffusionPolicy:
    """The DiffusionPolicy that config `cfg` (a `policy:` block, resolved here) describes; refuses,
    naming the key, anything but our own classes with their declared arguments."""
    if OmegaConf.is_config(cfg):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(cfg, Mapping):
        raise PolicyConfigError(f"{where}: expected a mapping, got {type(cfg).__name__}")
    if cfg.get("_target_") != POLICY_TARGET:
        raise PolicyConfigError(f"{where}._target_={cfg.get('_target_')!r}: expected {POLICY_TARGET!r}")
    missing = [k for k in PARTS if k not in cfg]
    if missing:
        raise PolicyConfigError(f"{where}: lacks {missing}")
    parts = {key: _part(key, cfg[key], f"{where}.{key}") for key in PARTS}
    rest = _arguments(DiffusionPolicy, {k: v for k, v in cfg.items() if k != "_target_" and k not in PARTS},
                      where, set(PARTS))
    return DiffusionPolicy(**parts, **rest)
