"""Shared helpers of the evaluation tests: a tiny trained run (real checkpoints) and eval overrides."""
from __future__ import annotations

import os

from helpers_train import make_buffer, tiny_overrides, train_workspace

_RUNS: dict[str, str] = {}


def make_tiny_run(root: str | os.PathLike, n_epochs: int = 2) -> str:
    """Train the tiny config for `n_epochs` (a checkpoint every epoch); returns the run dir."""
    root = os.fspath(root)
    buffer = make_buffer(os.path.join(root, "synthetic.zarr"), n_episodes=4, length=16)
    overrides = tiny_overrides([buffer]) + [f"training.num_epochs={n_epochs}", "training.checkpoint_every=1"]
    run_dir = os.path.join(root, "run")
    train_workspace(overrides, run_dir).run()
    return run_dir


def shared_tiny_run(tmp_path_factory) -> str:
    """One tiny run per test session, whichever eval test module asks first."""
    if "run" not in _RUNS:
        _RUNS["run"] = make_tiny_run(tmp_path_factory.mktemp("tiny_run"))
    return _RUNS["run"]


def eval_overrides(run_dir: str, eval_dir: str, **extra) -> list[str]:
    """A quick sweep on the sim: two cases, two trials each, short trials, 2 DDIM steps, erring evaluators,
    no wandb run."""
    values = {"run_dir": run_dir, "eval_dir": eval_dir, "cases": "[0,1]", "n_trials": 2,
              "rollout.time_limit_s": 1.2, "policy.num_inference_steps": 2, "progress": "false",
              "ballot.error_rate": 0.3, "stop_key": "null", "logging.mode": "disabled", **extra}
    return [f"{k}={v}" for k, v in values.items()]
