"""What an evaluation will do, settled before a trial runs (`EvalPlan`), and the protocol its vote store
fixes (`protocol`): a resume with another protocol is refused instead of mixing results.

The protocol is versioned. Version 2 (`PROTOCOL_VERSION`) stores every entry, an unused option as its
null value, and its own number. Eval dirs begun before versions (version 1, no `version` entry) stored an
optional entry only where it was used; they resume under that rule, so their protocol compares equal.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig

from diffusion_framework.common.manifest import RunManifest
from diffusion_framework.eval.rollout import RolloutConfig
from diffusion_framework.eval.sweep import CheckpointInfo

PROTOCOL_VERSION = 2
# Version 1 left these out where they had this value (the option unused).
UNUSED_IN_V1 = {"actions_per_inference": None, "inference_s": 0.0, "network_s": 0.0, "heldout_trials": 0,
                "task": None, "case_seed": None, "operator_evaluators": [], "operator_arranger": None}


def protocol_version(stored: dict[str, Any] | None) -> int:
    """The protocol version of an eval dir's vote store: the current one for a new store, 1 for a store
    begun before versions (it has no `version` entry)."""
    if stored is None:
        return PROTOCOL_VERSION
    return int(stored.get("version", 1))


@dataclass(frozen=True)
class EvalPlan:
    """One evaluation: checkpoints x cases x trials (+ held-out trials of the chosen one) of the policy on the
    scenes of `task_cfg`, judged by `evaluators`, arranged by `arranger`, with the policy settings as this
    machine resolved them. `judges_own_data` / `arranges_own_data`: who also collected the training data
    (allowed by allow_operator_evaluators, then recorded). `layouts`: the case_seed drawn from and training's
    (sim), or None. `evaluated_on`: the task of `task=<name>` when it is not the policy's own."""

    checkpoints: list[CheckpointInfo]
    run_dir: str
    eval_dir: str
    manifest: RunManifest
    shape_meta: dict[str, Any]
    task_cfg: DictConfig
    evaluated_on: str | None
    layouts: dict[str, Any] | None
    cases: list[int]
    n_trials: int
    heldout_trials: int
    seed: int
    evaluators: list[str]
    arranger: str
    judges_own_data: list[str]
    arranges_own_data: str | None
    policy_settings: dict[str, Any]
    workers: int

    def protocol(self, rollout: RolloutConfig, ballot: dict[str, Any], env: dict[str, Any],
                 version: int = PROTOCOL_VERSION) -> dict[str, Any]:
        """The entries the vote store fixes (beside the evaluators), in the form of protocol `version`."""
        entries = {"seed": self.seed, "ballot": ballot, "policy": self.policy_settings,
                   "time_limit_s": rollout.time_limit_s, "latency_s": rollout.latency_s,
                   "actions_per_inference": rollout.actions_per_inference, "inference_s": rollout.inference_s,
                   "network_s": rollout.network_s, "env": env, "heldout_trials": self.heldout_trials,
                   "task": self.evaluated_on, "case_seed": self.layouts["case_seed"] if self.layouts else None,
                   "operator_evaluators": self.judges_own_data, "operator_arranger": self.arranges_own_data}
        if version == 1:
            return {k: v for k, v in entries.items() if k not in UNUSED_IN_V1 or v != UNUSED_IN_V1[k]}
        if version != PROTOCOL_VERSION:
            raise ValueError(f"{self.eval_dir}: its votes.sqlite has protocol version {version}; this code knows "
                             f"versions 1 and {PROTOCOL_VERSION}: evaluate into another eval dir")
        return {"version": version, **entries}
