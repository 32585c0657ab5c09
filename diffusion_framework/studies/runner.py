"""Run a study's stages as the commands a person would type, each once, resumably.

Every stage is a `collect.py`, `train.py` or `eval_real.py` command. The runner prints it, sends
its output to `<study root>/logs/`, and marks it done (`done/`) only when it exits cleanly, so a
re-run skips what finished and resumes what was cut off (the commands resume themselves: a
collection appends to its buffer, training continues from latest.ckpt, an evaluation after its
last complete trial). Buffers and runs are named by what they hold (task, camera placement,
demonstrations, architecture, initial weights), so studies at one scale share them: demo_scaling
after table1 trains nothing twice.
"""
from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Sequence

from omegaconf import DictConfig, OmegaConf

from diffusion_framework.common.atomic import write_json_atomically
from diffusion_framework.common.paths import CONF_DIR, REPO_ROOT
from diffusion_framework.studies.scale import Scale

EXPERT = "scripted_expert"       # the operator recorded with the sim's demonstrations


class StageFailed(RuntimeError):
    """A stage's command exited with an error; the rest of the study goes on without what needs it."""


def task_facts(task: str) -> DictConfig:
    """conf/task/<task>.yaml: its cases and the paper's facts (paper.n_demos, paper.vpr, ...)."""
    path = os.path.join(CONF_DIR, "task", f"{task}.yaml")
    if not os.path.isfile(path):
        known = sorted(f[:-5] for f in os.listdir(os.path.join(CONF_DIR, "task")) if f.endswith(".yaml"))
        raise ValueError(f"task {task!r}: no {path}; the tasks are {', '.join(known)}")
    return OmegaConf.load(path)


@dataclass(frozen=True)
class Buffer:
    """A replay buffer of scripted demonstrations of one task at one camera placement, holding
    exactly `n_demos` (its name says so, so no study trains on another's top-up)."""

    task: str
    path: str
    n_demos: int
    n_cases: int
    camera: str


def architecture_overrides(arch: str, scale: Scale) -> list[str]:
    """train.py overrides that pick a Table I architecture (conf/experiment/table1/) at this scale."""
    if not os.path.isfile(os.path.join(CONF_DIR, "experiment", "table1", f"{arch}.yaml")):
        raise ValueError(f"architecture {arch!r}: no conf/experiment/table1/{arch}.yaml")
    return [f"+experiment/table1={arch}", *scale.architecture.get(arch, [])]


def _flat(name: str) -> str:
    return name.replace("/", "__")


class Runner:
    """Runs stages under `root` (runs/, logs/, done/, stages.jsonl) with buffers under
    <data_root>/study_<scale>/. `planned`: every stage's command line, run or (dry) not."""

    def __init__(self, root: str, scale: Scale, data_root: str = "data", dry_run: bool = False,
                 python: str = sys.executable):
        self.root, self.scale, self.dry_run, self.python = root, scale, dry_run, python
        self.data_dir = os.path.join(data_root, f"study_{scale.name}")
        self.planned: list[list[str]] = []
        self.failures: list[str] = []
        self.started = time.monotonic()

    # ---- the three stages --------------------------------------------------------------------
    def buffer(self, task: str, camera: str = "sim", n_demos: int | None = None) -> Buffer:
        """The task's demonstrations at this scale (its paper demo count, or `n_demos`), collected
        by the scripted expert with noise injection if the buffer holds fewer."""
        facts = task_facts(task)
        cases = self.scale.n_cases(int(facts.n_cases))
        demos = n_demos or self.scale.n_demos(int(facts.paper.n_demos), cases)
        name = f"{task}{'' if camera == 'sim' else '_' + camera}_{demos}demos"
        path = os.path.join(self.data_dir, f"{name}.zarr")
        have = self._episodes(path)
        if have < demos:
            self._stage("collect", name, [
                "collect.py", f"task={task}", *self.task_size(cases), f"camera@env.cameras={camera}",
                "teleop=scripted", f"operator={EXPERT}", *self.scale.collect,
                f"n_episodes={demos - have}", f"seed={have}", f"start_case={have}", f"dataset_path={path}"])
        return Buffer(task, path, demos, cases, camera)

    def train(self, name: str, buffers: Sequence[Buffer], overrides: Sequence[str] = ()) -> str:
        """Train on `buffers` (the last one's task is the policy's task) into runs/<name>; its run dir."""
        task = buffers[-1]
        run_dir = os.path.join(self.root, "runs", name)
        self._stage("train", name, [
            "train.py", f"task={task.task}", *self.task_size(task.n_cases),
            f"training.dataset_paths=[{','.join(b.path for b in buffers)}]",
            *self.scale.train_overrides(list(dict.fromkeys(b.task for b in buffers))), *overrides,
            "training.resume=true", f"hydra.run.dir={run_dir}"])
        return run_dir

    def evaluate(self, run_dir: str, overrides: Sequence[str] = (), eval_name: str = "eval") -> dict | None:
        """Sweep the run's checkpoints in the sim with the simulated panel; the eval summary (None
        when dry or failed)."""
        eval_dir = os.path.join(run_dir, eval_name)
        name = os.path.relpath(eval_dir, os.path.join(self.root, "runs"))
        self._stage("evaluate", name, ["eval_real.py", "env=sim", f"run_dir={run_dir}", *self.scale.evaluate,
                                       *overrides, f"eval_dir={eval_dir}"])
        return read_summary(eval_dir)

    def cell(self, fn, *args, **kwargs) -> Any:
        """fn(*args) with a failed stage recorded and the study going on (None for that cell)."""
        try:
            return fn(*args, **kwargs)
        except StageFailed as err:
            self.failures.append(str(err))
            print(f"!! {err}", flush=True)
            return None

    # ---- bookkeeping -------------------------------------------------------------------------
    def task_size(self, n_cases: int) -> list[str]:
        """The task overrides of this scale's image size and `n_cases` cases."""
        h, w = self.scale.image_size
        return [f"task.image_size=[{h},{w}]", f"task.n_cases={n_cases}"]

    def _episodes(self, path: str) -> int:
        if not os.path.exists(path):
            return 0
        from diffusion_framework.data.replay_buffer import ReplayBuffer
        return ReplayBuffer.open(path).n_episodes

    def _stage(self, kind: str, name: str, argv: list[str]) -> None:
        marker = os.path.join(self.root, "done", f"{kind}-{_flat(name)}.json")
        if os.path.exists(marker):
            print(f"== {kind} {name}: done before", flush=True)
            return
        self.planned.append(argv)
        command = shlex.join([self.python, *argv])
        log = os.path.join(self.root, "logs", f"{kind}-{_flat(name)}.log")
        print(f"== {kind} {name} ({self.elapsed()} into the study)\n   {command}", flush=True)
        if self.dry_run:
            return
        os.makedirs(os.path.dirname(log), exist_ok=True)
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"),
               "WANDB_MODE": os.environ.get("WANDB_MODE", "offline")}
        start = time.monotonic()
        with open(log, "a") as out:
            rc = subprocess.run([self.python, *argv], cwd=REPO_ROOT, stdout=out, stderr=subprocess.STDOUT,
                                env=env).returncode
        seconds = time.monotonic() - start
        record = {"stage": kind, "name": name, "seconds": round(seconds, 1), "rc": rc, "command": command,
                  "finished": time.strftime("%Y-%m-%d %H:%M:%S")}
        with open(os.path.join(self.root, "stages.jsonl"), "a") as f:
            f.write(json.dumps(record) + "\n")
        if rc != 0:
            with open(log) as f:
                tail = "".join(f.readlines()[-15:])
            raise StageFailed(f"{kind} {name} failed (exit {rc}); its log: {log}\n{tail}")
        write_json_atomically(marker, record)
        print(f"   done in {_minutes(seconds)} (log: {log})", flush=True)

    def elapsed(self) -> str:
        return _minutes(time.monotonic() - self.started)


def read_summary(eval_dir: str) -> dict | None:
    path = os.path.join(eval_dir, "summary.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def stage_seconds(root: str) -> dict[str, float]:
    """Seconds spent per stage kind over every run of the study (stages.jsonl), and in all."""
    totals: dict[str, float] = {}
    path = os.path.join(root, "stages.jsonl")
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                r = json.loads(line)
                totals[r["stage"]] = totals.get(r["stage"], 0.0) + r["seconds"]
    totals["all"] = sum(totals.values())
    return totals


def _minutes(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s:02d} s" if m else f"{s} s"
