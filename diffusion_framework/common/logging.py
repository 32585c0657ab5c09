"""Run logging: wandb (offline by default, never needs a login) plus a local JSON-lines file.

Training runs (job_type "train") and their evaluations (job_type "eval") carry the same tags
(`task:<name>`, `encoder:<name>`, `denoiser:<name>`); the jobs of one Hydra multirun share a
group, and an evaluation joins its training run's group. What a run was logged as is written to
`<run_dir>/wandb_run.json`, which is how an evaluation finds its training run's name and group.
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from typing import Any

from diffusion_framework.common.atomic import write_json_atomically

MODES = ("offline", "online", "disabled")
DEFAULT_PROJECT = "diffusion_framework"
RUN_INFO = "wandb_run.json"


def run_tags(tasks: Iterable[str], encoder: str, denoiser: str) -> list[str]:
    """The tags a run is found by: one per task, then its encoder and denoiser."""
    return [*(f"task:{t}" for t in tasks), f"encoder:{encoder}", f"denoiser:{denoiser}"]


def read_run_info(run_dir: str) -> dict[str, Any] | None:
    """What the run in `run_dir` was logged to wandb as ({project, name, id, group, job_type}), or None
    where it was not logged (logging.mode=disabled, or a run from before this file existed)."""
    path = os.path.join(run_dir, RUN_INFO)
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


class RunLogger:
    """Logs scalar dicts to wandb (unless disabled) and appends them to `<run_dir>/logs.jsonl`;
    `run` is the wandb run (None when disabled), for media."""

    def __init__(self, run_dir: str, mode: str = "offline", project: str = DEFAULT_PROJECT,
                 name: str | None = None, config: Mapping | None = None, run_id: str | None = None,
                 group: str | None = None, tags: Iterable[str] = (), job_type: str | None = None):
        if mode not in MODES:
            raise ValueError(f"logging.mode={mode!r}; expected one of {MODES}")
        os.makedirs(run_dir, exist_ok=True)
        self.path = os.path.join(run_dir, "logs.jsonl")
        self.run = None
        self.run_id = run_id
        if mode != "disabled":
            import wandb

            self.run = wandb.init(project=project, name=name, dir=run_dir, mode=mode, id=run_id,
                                  resume="allow" if run_id else None, config=dict(config or {}),
                                  group=group, tags=list(tags), job_type=job_type,
                                  settings=wandb.Settings(console="off", silent=True))
            self.run_id = self.run.id
            info = {"project": project, "name": self.run.name, "id": self.run.id, "group": group,
                    "job_type": job_type}
            write_json_atomically(os.path.join(run_dir, RUN_INFO), info, indent=2)

    def log(self, metrics: Mapping[str, Any], step: int) -> None:
        values = {k: float(v) for k, v in metrics.items()}
        if self.run is not None:
            self.run.log(values, step=step)
        with open(self.path, "a") as f:
            f.write(json.dumps({"step": step, **values}) + "\n")

    def finish(self) -> None:
        if self.run is not None:
            self.run.finish()
            self.run = None
