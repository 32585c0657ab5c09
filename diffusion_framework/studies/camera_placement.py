"""The paper's camera-placement generalisation: the wrist camera fixed, the global one at two
placements x 40 demos, a fine-tune of 100 epochs, evaluated at placements never seen in training."""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from omegaconf import MISSING

from diffusion_framework.studies.runner import Runner, architecture_overrides
from diffusion_framework.studies.scale import Scale
from diffusion_framework.studies.table1 import train_from_scratch
from diffusion_framework.studies.tables import legend, markdown, vpr_cell


@dataclass
class CameraPlacement:
    task: str = "block_pick"
    architecture: str = "fpn_transformer"
    train_cameras: list[str] = field(default_factory=lambda: ["sim", "sim_side"])   # conf/camera/
    demos_per_camera: int = 40
    eval_cameras: list[str] = field(default_factory=lambda: ["sim", "sim_side", "sim_left", "sim_low"])
    finetune: list[str] = field(default_factory=lambda: ["training.num_epochs=100"])
    scale: Scale = MISSING

    def run(self, runner: Runner) -> str:
        base = runner.cell(train_from_scratch, runner, self.task, self.architecture)  # at the task's camera, sim
        demos = max(1, round(self.demos_per_camera * runner.scale.demo_fraction))
        policies = {"trained at sim": base}
        if base is not None:
            buffers = [runner.buffer(self.task, camera=c, n_demos=demos) for c in self.train_cameras]
            name = "+".join(self.train_cameras)
            policies[f"fine-tuned on {name}"] = runner.cell(
                runner.train, f"{self.task}_{name}_{demos}demos/{self.architecture}_finetuned", buffers,
                [*architecture_overrides(self.architecture, runner.scale), *self.finetune,
                 f"training.init_from={os.path.join(base, 'checkpoints', 'latest.ckpt')}"])
        rows = []
        for policy, run_dir in policies.items():
            row = [policy]
            for camera in self.eval_cameras:
                moved = camera != "sim"  # the sim's own placement: the run's plain evaluation (Table I's)
                summary = None if run_dir is None else runner.cell(
                    runner.evaluate, run_dir, [f"camera@env.cameras={camera}"] if moved else [],
                    eval_name=f"eval_camera_{camera}" if moved else "eval")
                row.append(vpr_cell(summary))
            rows.append(row)
        seen = set(self.train_cameras) | {"sim"}
        header = ["policy"] + [f"{c} ({'seen' if c in seen else 'unseen'})" for c in self.eval_cameras]
        return (f"# Camera placement: {self.task} ({self.architecture}), global camera moved\n\n"
                + markdown(header, rows) + "\n\n" + legend(runner.scale.name)
                + " seen/unseen: whether the fine-tuned policy's demonstrations had that placement "
                  "(the base policy saw only sim).\n")
