"""The paper's multi-task fine-tuning: a policy trained on Basketball, fine-tuned on Basketball +
BlockPick for 50 epochs, against BlockPick trained from scratch for the same budget (Table I's
BlockPick cell where the budgets are the scale's). The fine-tuned policy is evaluated on both tasks:
does it keep Basketball?"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from omegaconf import MISSING

from diffusion_framework.studies.runner import Runner, architecture_overrides
from diffusion_framework.studies.scale import Scale
from diffusion_framework.studies.table1 import train_from_scratch
from diffusion_framework.studies.tables import NOT_RUN, legend, markdown, vpr_cell


@dataclass
class MultitaskFinetune:
    pretrain_task: str = "basketball"
    task: str = "block_pick"
    architecture: str = "fpn_transformer"
    pretrain: list[str] = field(default_factory=lambda: ["training.num_epochs=650"])  # the paper's checkpoint
    finetune: list[str] = field(default_factory=lambda: ["training.num_epochs=50"])   # the fine-tune's budget
    scale: Scale = MISSING

    def run(self, runner: Runner) -> str:
        arch = architecture_overrides(self.architecture, runner.scale)
        first, second = runner.buffer(self.pretrain_task), runner.buffer(self.task)
        on_first = [f"task={first.task}", *runner.task_size(first.n_cases)]  # the policy on the pretraining task
        pretrained = runner.cell(train_from_scratch, runner, self.pretrain_task, self.architecture, self.pretrain)
        budget = " ".join(self.finetune) or "the scale's"
        rows = [[f"{first.task} policy (pretrained)", first.task, " ".join(self.pretrain) or "the scale's",
                 NOT_RUN, vpr_cell(runner.cell(runner.evaluate, pretrained) if pretrained else None)]]
        if pretrained is not None:
            init = os.path.join(pretrained, "checkpoints", "latest.ckpt")
            tuned = runner.cell(runner.train, f"{first.task}+{second.task}_{second.n_demos}demos/"
                                f"{self.architecture}_finetuned", [first, second],
                                [*arch, *self.finetune, f"training.init_from={init}"])
            rows.append([f"fine-tuned from the {first.task} policy", f"{first.task} + {second.task}", budget,
                         vpr_cell(runner.cell(runner.evaluate, tuned) if tuned else None),
                         vpr_cell(runner.cell(runner.evaluate, tuned, on_first, eval_name=f"eval_{first.task}")
                                  if tuned else None)])
        scratch = runner.cell(train_from_scratch, runner, self.task, self.architecture, self.finetune)
        rows.append(["from scratch", second.task, budget,
                     vpr_cell(runner.cell(runner.evaluate, scratch) if scratch else None), NOT_RUN])
        return (f"# Multi-task fine-tuning: {self.task} ({self.architecture})\n\n"
                + markdown(["policy", "trained on", "budget", f"{self.task} VPR", f"{first.task} VPR"], rows)
                + "\n\n" + legend(runner.scale.name)
                + f" The fine-tuned policy's {first.task} column: does it keep the task it was pretrained on?\n")
