"""Data: crash-safe zarr replay buffers, windows over episodes, normalisation, rotations.

The torch-based parts (EpisodeDataset, LinearNormalizer) load lazily, so a collector that
only writes buffers does not pay for importing torch.
"""
from __future__ import annotations

import importlib
from typing import Any

from diffusion_framework.data.obs import raw_obs_to_policy_obs
from diffusion_framework.data.replay_buffer import (
    BufferLockedError,
    EpisodeDataError,
    EpisodeMetaError,
    NotAReplayBufferError,
    ReplayBuffer,
    ReplayBufferError,
    ReplayBufferNotFoundError,
)
from diffusion_framework.data.sampler import SequenceSampler

_LAZY = {"EpisodeDataset": "diffusion_framework.data.dataset",
         "LinearNormalizer": "diffusion_framework.data.normalizer"}

__all__ = [
    "BufferLockedError", "EpisodeDataError", "EpisodeDataset", "EpisodeMetaError", "LinearNormalizer",
    "NotAReplayBufferError", "ReplayBuffer", "ReplayBufferError", "ReplayBufferNotFoundError",
    "SequenceSampler", "raw_obs_to_policy_obs",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
