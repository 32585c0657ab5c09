"""The paper's demonstration scaling: PickSmall on 60 demos, PickBig on 120, PickBigV2 on 240.

The paper's three points change the task with the count. `other_counts` trains a task again at
another count (by default PickBig at PickSmall's 60), so that PickSmall 60 -> PickBig 60 is the
task's effect and PickBig 60 -> PickBig 120 the count's. A buffer's first n demonstrations are the
same episodes whatever its size (collection is seeded by episode), so the smaller set is a subset
of the larger one.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from omegaconf import MISSING

from diffusion_framework.studies.runner import Runner, task_facts
from diffusion_framework.studies.scale import Scale
from diffusion_framework.studies.table1 import train_and_evaluate
from diffusion_framework.studies.tables import NOT_RUN, legend, markdown, vpr_cell


@dataclass
class DemoScaling:
    tasks: list[str] = field(default_factory=lambda: ["pick_small", "pick_big", "pick_big_v2"])
    architecture: str = "fpn_transformer"     # the paper's best
    other_counts: dict[str, list[int]] = field(default_factory=lambda: {"pick_big": [60]})  # paper demos
    scale: Scale = MISSING

    def __post_init__(self):
        unknown = sorted(set(self.other_counts) - set(self.tasks))
        if unknown:
            raise ValueError(f"study.other_counts: {unknown} not in study.tasks {self.tasks}")
        bad = {t: c for t, cs in self.other_counts.items() for c in cs if c < 1}
        if bad:
            raise ValueError(f"study.other_counts: {bad}: expected counts of at least 1 demonstration")

    def run(self, runner: Runner) -> str:
        rows = []
        for task in self.tasks:
            facts = task_facts(task)
            cases = runner.scale.n_cases(int(facts.n_cases))
            paper_demos = int(facts.paper.n_demos)
            for count in sorted({paper_demos, *self.other_counts.get(task, [])}):
                demos = runner.scale.n_demos(count, cases)
                cell = runner.cell(train_and_evaluate, runner, task, self.architecture, n_demos=demos)
                rows.append([task, str(demos), str(count), vpr_cell(cell),
                             f"{facts.paper.vpr[self.architecture]:.3g}" if count == paper_demos else NOT_RUN])
        return (f"# Demonstration scaling ({self.architecture})\n\n"
                + markdown(["task", "demos", "paper's demos", "VPR, ours", "VPR, paper"], rows)
                + "\n\n" + legend(runner.scale.name)
                + " A task at two counts separates the count's effect from the task's; the paper ran each "
                  "task at one count (its VPR is shown there).\n")
