"""The typed task config: conf/task/*.yaml start from `TaskConfig` (`/schema/task/base@_here_`).

A task config says what collection, training and evaluation need to know about a task: its name, its
replay buffer, the cameras' image size, the observations and actions (`shape_meta`), its cases and time
limit, its simulated twin (`sim`) and the paper's facts about it (`paper`). A misspelt key or a value of
the wrong type in a task yaml, in an experiment preset or on the command line is an error naming the key
when the config is composed. The values are checked where they are used (`env.factory.task_info`, the
sim task's constructor). Free-form by design: `shape_meta.obs` (one entry per observation name, each with
the keys its type needs) and `paper.vpr` (architecture -> the paper's VPR).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from omegaconf import MISSING


@dataclass
class SimTaskConfig:
    """`task.sim`: the simulated twin, `diffusion_framework.sim.tasks.<task>`; its cases (initial layouts)
    derive from `case_seed`, each episode adds placement noise of up to `jitter_m` (m) and `jitter_yaw`
    (rad) around its case's layout."""

    task: str = MISSING
    case_seed: int = 0
    jitter_m: float = 0.01
    jitter_yaw: float = 0.15


@dataclass
class PaperFacts:
    """`task.paper`: the paper's Table I row (shared/paper/table1_tasks.csv): demonstrations, cases, the
    mean demonstration length, the VPR per architecture (res18_unet, ...), what the task is."""

    n_demos: int = MISSING
    n_cases: int = MISSING
    avg_length_s: float = MISSING
    vpr: Dict[str, float] = MISSING
    description: str = MISSING


@dataclass
class ActionMeta:
    """`task.shape_meta.action`: the action's shape, e.g. [7] (target eef pose x y z ox oy oz + gripper PWM)."""

    shape: List[int] = MISSING


@dataclass
class ShapeMeta:
    """`task.shape_meta`: `obs` maps each observation name to its spec, `{type: rgb}` for a camera (shape
    (3, *image_size)) or `{type: low_dim, keys: [...], shape: [D]}` for buffer keys concatenated
    (data/obs.py reads it; `keys` defaults to the name, `shape` is optional); `action` its shape."""

    obs: Dict[str, Any] = MISSING
    action: ActionMeta = field(default_factory=ActionMeta)


@dataclass
class TaskConfig:
    """conf/task/<name>.yaml. `image_size`: H, W of both cameras, as recorded and as trained; `n_cases`:
    the task's cases (initial layouts), on hardware as in the simulation; `time_limit_s`: an episode or
    trial ends after this long. `sim`: null for a task without a simulated twin; `paper`: null for a task
    not in the paper. Every task yaml sets name, dataset_path, shape_meta, n_cases and time_limit_s (the
    studies and multi-task training read them from the yaml itself)."""

    name: str = MISSING
    dataset_path: Optional[str] = MISSING
    image_size: List[int] = field(default_factory=lambda: [96, 96])
    shape_meta: ShapeMeta = MISSING
    n_cases: int = MISSING
    time_limit_s: float = MISSING
    paper: Optional[PaperFacts] = None
    sim: Optional[SimTaskConfig] = None
