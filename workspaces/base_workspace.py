"""Workspace base: a run built from a Hydra config, its output dir, and its checkpoints."""
from __future__ import annotations

import os
import random
from typing import Any

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from diffusion_framework.common.checkpoint import copy_checkpoint, load_checkpoint, save_checkpoint


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def get_rng_state() -> dict[str, Any]:
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class BaseWorkspace:
    """Owns `cfg`, the output dir and the checkpoint format.

    Subclasses fill `self.stateful` (name -> object with state_dict/load_state_dict) and may
    extend `extra_state` / `load_extra_state` for plain values.
    """

    def __init__(self, cfg: DictConfig, output_dir: str | None = None,
                 choices: dict[str, str | None] | None = None):
        self.cfg = cfg
        self._output_dir = output_dir
        self._choices = choices
        self.stateful: dict[str, Any] = {}
        self.epoch = 0
        self.global_step = 0
        self.wandb_run_id: str | None = None

    @property
    def output_dir(self) -> str:
        if self._output_dir is None:
            self._output_dir = HydraConfig.get().runtime.output_dir
        return self._output_dir

    @property
    def choices(self) -> dict[str, str | None]:
        """The config group choices (`encoder: resnet18`, ...): as given, else the running Hydra app's."""
        if self._choices is None:
            self._choices = OmegaConf.to_container(HydraConfig.get().runtime.choices)
        return self._choices

    def checkpoint_path(self, tag: str = "latest") -> str:
        """`checkpoints/latest.ckpt` or, for an epoch number, `checkpoints/epoch=0050.ckpt`."""
        name = f"epoch={int(tag):04d}.ckpt" if str(tag).isdigit() else f"{tag}.ckpt"
        return os.path.join(self.output_dir, "checkpoints", name)

    def extra_state(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "global_step": self.global_step, "wandb_run_id": self.wandb_run_id}

    def load_extra_state(self, payload: dict[str, Any]) -> None:
        self.epoch = int(payload["epoch"])
        self.global_step = int(payload["global_step"])
        self.wandb_run_id = payload.get("wandb_run_id")

    def resolved_config(self) -> dict[str, Any]:
        return OmegaConf.to_container(self.cfg, resolve=True)

    def checkpoint_payload(self) -> dict[str, Any]:
        payload = {"cfg": self.resolved_config(), "rng": get_rng_state()}
        payload.update({name: obj.state_dict() for name, obj in self.stateful.items()})
        payload.update(self.extra_state())
        return payload

    def save_checkpoint(self, paths: str | list[str]) -> None:
        """Write the full run state to the first path (atomically); the others become copies of it."""
        first, *others = [paths] if isinstance(paths, str) else paths
        save_checkpoint(first, self.checkpoint_payload())
        for path in others:
            copy_checkpoint(first, path)

    def load_checkpoint(self, path: str) -> dict[str, Any]:
        """Restore everything `save_checkpoint` wrote, RNG states included."""
        payload = load_checkpoint(path, required=("cfg", "rng", *self.stateful, "epoch", "global_step"))
        for name, obj in self.stateful.items():
            obj.load_state_dict(payload[name])
        self.load_extra_state(payload)
        set_rng_state(payload["rng"])
        return payload
