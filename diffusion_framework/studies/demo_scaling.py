"""The paper's demonstration scaling: PickSmall on 60 demos, PickBig on 120, PickBigV2 on 240."""
from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import MISSING

from diffusion_framework.studies.runner import Runner, task_facts
from diffusion_framework.studies.scale import Scale
from diffusion_framework.studies.table1 import train_and_evaluate
from diffusion_framework.studies.tables import legend, markdown, vpr_cell


@dataclass
class DemoScaling:
    tasks: list[str] = field(default_factory=lambda: ["pick_small", "pick_big", "pick_big_v2"])
    architecture: str = "fpn_transformer"     # the paper's best
    scale: Scale = MISSING

    def run(self, runner: Runner) -> str:
        rows = []
        for task in self.tasks:
            facts = task_facts(task)
            cell = runner.cell(train_and_evaluate, runner, task, self.architecture)
            demos = runner.scale.n_demos(int(facts.paper.n_demos), runner.scale.n_cases(int(facts.n_cases)))
            rows.append([task, str(demos), str(facts.paper.n_demos), vpr_cell(cell),
                         f"{facts.paper.vpr[self.architecture]:.3g}"])
        return (f"# Demonstration scaling ({self.architecture})\n\n"
                + markdown(["task", "demos", "paper's demos", "VPR, ours", "VPR, paper"], rows)
                + "\n\n" + legend(runner.scale.name) + "\n")
