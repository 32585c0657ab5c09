"""Run logging: wandb (offline by default, never needs a login) plus a local JSON-lines file."""
from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

MODES = ("offline", "online", "disabled")


class RunLogger:
    """Logs scalar dicts to wandb (unless disabled) and appends them to `<run_dir>/logs.jsonl`."""

    def __init__(self, run_dir: str, mode: str = "offline", project: str = "diffusion_framework",
                 name: str | None = None, config: Mapping | None = None, run_id: str | None = None):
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
                                  settings=wandb.Settings(console="off", silent=True))
            self.run_id = self.run.id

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
