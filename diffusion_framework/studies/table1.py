"""The paper's Table I: every task x the four architectures at the paper's demonstration counts."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

from omegaconf import MISSING

from diffusion_framework.studies.runner import Runner, architecture_overrides, task_facts
from diffusion_framework.studies.scale import Scale
from diffusion_framework.studies.tables import legend, markdown, vpr_cell

TASKS = ["pick_place", "block_pick", "basketball", "ring_toss", "cup_stack", "shape_distinguish",
         "which_cube", "pick_small", "pick_big", "pick_big_v2"]
ARCHITECTURES = ["res18_unet", "res18_transformer", "res34_transformer", "fpn_transformer"]


def train_from_scratch(runner: Runner, task: str, arch: str, overrides: Sequence[str] = (),
                       n_demos: int | None = None) -> str:
    """A Table I training: the task's buffer at this scale (or of `n_demos`), from scratch; its run
    dir (shared by the studies that need the same policy)."""
    buffer = runner.buffer(task, n_demos=n_demos)
    tag = "_" + "_".join(o.replace("=", "-").replace("/", "-") for o in overrides) if overrides else ""
    return runner.train(f"{buffer.task}_{buffer.n_demos}demos/{arch}{tag}", [buffer],
                        [*architecture_overrides(arch, runner.scale), *overrides])


def train_and_evaluate(runner: Runner, task: str, arch: str, n_demos: int | None = None) -> dict | None:
    """One Table I cell: a training from scratch and its checkpoint sweep's summary."""
    return runner.evaluate(train_from_scratch(runner, task, arch, n_demos=n_demos))


@dataclass
class Table1:
    tasks: list[str] = field(default_factory=lambda: list(TASKS))
    architectures: list[str] = field(default_factory=lambda: list(ARCHITECTURES))
    scale: Scale = MISSING

    def run(self, runner: Runner) -> str:
        rows = []
        for task in self.tasks:
            facts = task_facts(task)
            cells = [runner.cell(train_and_evaluate, runner, task, arch) for arch in self.architectures]
            demos = runner.scale.n_demos(int(facts.paper.n_demos), runner.scale.n_cases(int(facts.n_cases)))
            row = [task, f"{demos} ({facts.paper.n_demos})"]
            for arch, cell in zip(self.architectures, cells):
                row += [vpr_cell(cell), f"{facts.paper.vpr[arch]:.3g}"]
            rows.append(row)
        header = ["task", "demos (paper)"] + [f"{a} {who}" for a in self.architectures for who in ("ours", "paper")]
        return ("# Table I: best-checkpoint VPR per task and architecture, ours beside the paper's\n\n"
                + markdown(header, rows) + "\n\n" + legend(runner.scale.name) + "\n")
