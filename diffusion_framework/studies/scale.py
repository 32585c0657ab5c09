"""How big a study runs: the cameras, the cases and demonstrations per task, and the overrides each
stage's command gets. `paper` is the paper's size (a GPU); `cpu_small` fits a 2-core CPU."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

from omegaconf import MISSING


@dataclass
class Scale:
    name: str = MISSING                          # names the study's buffers: data/study_<name>/
    image_size: list[int] = field(default_factory=lambda: [96, 96])
    max_cases: Optional[int] = None              # cases per task (null: all the task's, as the paper)
    demo_fraction: float = 1.0                   # of each task's paper.n_demos (ratios between tasks kept)
    collect: list[str] = field(default_factory=list)     # collect.py overrides
    train: list[str] = field(default_factory=list)       # train.py overrides of every training
    task_train: dict[str, list[str]] = field(default_factory=dict)  # ... and of a task's (its budget)
    architecture: dict[str, list[str]] = field(default_factory=dict)  # ... and per Table I architecture
    evaluate: list[str] = field(default_factory=list)    # eval_real.py overrides

    def __post_init__(self):
        if not 0 < self.demo_fraction <= 1:
            raise ValueError(f"scale.demo_fraction={self.demo_fraction}: expected a fraction in (0, 1]")
        if self.max_cases is not None and self.max_cases < 1:
            raise ValueError(f"scale.max_cases={self.max_cases}: expected at least 1 (or null: all)")

    def train_overrides(self, tasks: list[str]) -> list[str]:
        """train.py overrides of a training on `tasks`: every training's, then each task's in order."""
        return [*self.train, *(o for task in tasks for o in self.task_train.get(task, []))]

    def n_cases(self, task_cases: int) -> int:
        return min(task_cases, self.max_cases or task_cases)

    def n_demos(self, paper_demos: int, n_cases: int) -> int:
        """This scale's share of a paper demo count, at least one demonstration per case."""
        return max(n_cases, math.ceil(paper_demos * self.demo_fraction))
