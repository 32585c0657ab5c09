"""An evaluation shared on wandb: a run (job_type "eval") in its training run's group, named after it,
with the VPR table, the VPR-vs-epoch plot, a few trial videos and the best policy as a model artifact.

Offline by default (the run is written under `<eval_dir>/wandb/`; `wandb sync` uploads it later),
so nothing needs a login. `share_evaluation` is what `evaluate` calls once the report is written.
"""
from __future__ import annotations

import csv
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional

from omegaconf import DictConfig, OmegaConf

from diffusion_framework.common.logging import DEFAULT_PROJECT, MODES, RunLogger, read_run_info, run_tags
from diffusion_framework.common.manifest import manifest_path

log = logging.getLogger(__name__)


@dataclass
class EvalLoggingConfig:
    """eval_real.yaml's `logging.*`: `mode` offline | online | disabled; `project` (None: the training
    run's, else diffusion_framework); `name` (None: eval/<training run name>); `max_videos`: how many
    trial videos (one per camera and trial, the best checkpoint's first) are logged."""

    mode: str = "offline"
    project: Optional[str] = None
    name: Optional[str] = None
    max_videos: int = 4

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"logging.mode={self.mode!r}; expected one of {MODES}")
        if self.max_videos < 0:
            raise ValueError(f"logging.max_videos must be >= 0, got {self.max_videos}")


def _cell(value: str) -> Any:
    """A csv cell as a number where it is one; empty cells as None."""
    if value == "":
        return None
    try:
        return float(value)
    except ValueError:
        return value


def vpr_rows(eval_dir: str) -> tuple[list[str], list[list[Any]]]:
    """vpr.csv's header and rows (`case` mixes case numbers and "all")."""
    with open(os.path.join(eval_dir, "vpr.csv"), newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[_cell(v) for v in row] for row in rows[1:]]


def trial_videos(eval_dir: str, best_checkpoint: str | None, limit: int) -> list[Path]:
    """Up to `limit` of the camera videos under trials/, the best checkpoint's first."""
    trials = Path(eval_dir) / "trials"
    videos = sorted(trials.glob("**/*.mp4"), key=lambda p: (p.relative_to(trials).parts[0] != best_checkpoint, p))
    return videos[:limit]


def artifact_name(training_run: str) -> str:
    """A wandb artifact name (letters, digits, - _ .) for the best policy of `training_run`."""
    return "policy-" + re.sub(r"[^A-Za-z0-9._-]+", "-", training_run).strip("-")


def share_evaluation(logging_cfg: DictConfig | Mapping, eval_dir: str, run_dir: str,
                     summary: Mapping[str, Any]) -> str | None:
    """Log the evaluation written to `eval_dir` (summary.json's `summary`) of the training run in
    `run_dir`; returns the wandb run's id, None when logging.mode=disabled."""
    cfg: EvalLoggingConfig = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EvalLoggingConfig),
                                                                  logging_cfg))
    if cfg.mode == "disabled":
        return None
    import wandb

    training = read_run_info(run_dir) or {}
    training_name = training.get("name") or os.path.basename(os.path.normpath(run_dir))
    best = summary["best"]
    logger = RunLogger(eval_dir, mode=cfg.mode, project=cfg.project or training.get("project") or DEFAULT_PROJECT,
                       name=cfg.name or f"eval/{training_name}", job_type="eval", group=training.get("group"),
                       tags=run_tags(str(summary["task"]).split("+"), summary["encoder"], summary["denoiser"]),
                       config={"training_run": training_name, "training_run_id": training.get("id"),
                               "run_dir": run_dir, "eval_dir": eval_dir, "n_trials": summary["n_trials"],
                               "cases": summary["cases"], "policy": summary["policy"]})
    run = logger.run
    try:
        columns, rows = vpr_rows(eval_dir)
        media: dict[str, Any] = {"vpr": wandb.Table(columns=columns, data=rows, allow_mixed_types=True),
                                 "vpr_vs_epoch": wandb.Image(os.path.join(eval_dir, "vpr_vs_epoch.png"))}
        trials = Path(eval_dir) / "trials"
        for video in trial_videos(eval_dir, best["checkpoint"] if best else None, cfg.max_videos):
            media[f"trials/{video.relative_to(trials).with_suffix('')}"] = wandb.Video(str(video), format="mp4")
        run.log(media)
        if best is not None:
            run.summary.update({"best_checkpoint": best["checkpoint"], "best_vpr": best["vpr"]})
            artifact = wandb.Artifact(artifact_name(training_name), type="model",
                                      metadata={k: best[k] for k in ("checkpoint", "epoch", "vpr", "ci_low",
                                                                     "ci_high", "n")})
            artifact.add_file(os.path.realpath(os.path.join(eval_dir, "best.safetensors")), name="best.safetensors")
            artifact.add_file(manifest_path(run_dir), name="manifest.json")
            run.log_artifact(artifact)
        log.info("wandb: evaluation run %s (%s) in group %s%s", run.name, cfg.mode, training.get("group"),
                 f"; upload it with: wandb sync {os.path.dirname(run.dir)}" if cfg.mode == "offline" else "")
        return run.id
    finally:
        logger.finish()
