"""Checkpoint sweep: every checkpoint x every case x N trials, voted on and resumable.

The sweep owns the order of trials, their seeds, the vote store and the ballot; running a
trial is injected (``TrialRunner``), so the protocol is the same for the sim, the robot
and tests. Each trial's seed depends only on (seed, checkpoint, case, trial), so a resumed
sweep runs exactly the trials an uninterrupted one would. ``run_heldout`` evaluates the
checkpoint the sweep chose once more, on trials of its own, because its sweep VPR is the
maximum over checkpoints and so biased upwards.
"""
from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass, field
from typing import Any, Collection, Iterable, Iterator, Protocol, Sequence, runtime_checkable

from tqdm.auto import tqdm

from diffusion_framework.eval.ballot import Ballot, PanelBallot, TrialForVote, stable_int
from diffusion_framework.eval.votes import TrialKey, VoteStore
from diffusion_framework.eval.vpr import VPRTable, vpr_table

_EPOCH = re.compile(r"epoch[=_-]?(\d+)", re.IGNORECASE)
NOT_SWEPT = {"best.ckpt", "latest.ckpt", "last.ckpt"}
HELDOUT_SEED_OFFSET = 1_000_003  # held-out trials derive their seeds from seed + this
HELDOUT_SUFFIX = "@heldout"


@dataclass(frozen=True)
class CheckpointInfo:
    """What the sweep and the report need to know about a checkpoint: its name, file and epoch."""

    name: str
    path: str
    epoch: int | None


def heldout_name(chosen: str) -> str:
    """The name the chosen checkpoint's held-out trials are stored by: '<name>@heldout'."""
    return chosen + HELDOUT_SUFFIX


def heldout_checkpoint(chosen: CheckpointInfo) -> CheckpointInfo:
    """The chosen checkpoint under its held-out name (same file and epoch)."""
    return CheckpointInfo(name=heldout_name(chosen.name), path=chosen.path, epoch=chosen.epoch)


def checkpoint_epoch(path: str) -> int | None:
    """The epoch in a checkpoint's file name ('epoch=0050.ckpt', 'epoch_50.ckpt'), else None."""
    match = _EPOCH.search(os.path.basename(path))
    return int(match.group(1)) if match else None


def find_checkpoints(run_dir: str | None, checkpoints: str | Sequence[str] | None = None) -> list[CheckpointInfo]:
    """The checkpoints to sweep, ordered by epoch.

    Default: every ``*.ckpt`` below ``run_dir`` except aliases of others (latest/last/best
    and links) and anything inside an eval dir. ``checkpoints``: a glob or a list of
    paths/globs, relative to ``run_dir`` when they are not found as given.
    """
    if checkpoints is None:
        if not run_dir or not os.path.isdir(run_dir):
            raise FileNotFoundError(f"run_dir {run_dir!r} is not a folder; pass run_dir=outputs/<run>")
        candidates = sorted(glob.glob(os.path.join(run_dir, "**", "*.ckpt"), recursive=True))
        candidates = [p for p in candidates if os.path.basename(p) not in NOT_SWEPT and not os.path.islink(p)
                      and "eval" not in os.path.relpath(p, run_dir).split(os.sep)[:-1]]
    else:
        patterns = [checkpoints] if isinstance(checkpoints, str) else list(checkpoints)
        candidates = []
        for pattern in patterns:
            hits = sorted(glob.glob(pattern)) or (sorted(glob.glob(os.path.join(run_dir, pattern))) if run_dir else [])
            if not hits:
                raise FileNotFoundError(f"checkpoints={pattern!r} matches no file (also tried below run_dir={run_dir!r})")
            candidates += hits
    unique: dict[str, str] = {}
    for path in candidates:
        unique.setdefault(os.path.realpath(path), path)
    if not unique:
        raise FileNotFoundError(f"no checkpoint (*.ckpt) found below {run_dir!r}")
    found = [CheckpointInfo(name=os.path.splitext(os.path.basename(p))[0], path=p, epoch=checkpoint_epoch(p))
             for p in unique.values()]
    names = [c.name for c in found]
    clashes = sorted({n for n in names if names.count(n) > 1})
    if clashes:
        raise ValueError(f"checkpoints with the same file name {clashes} would share one row of results; "
                         "evaluate them in separate eval dirs")
    return sorted(found, key=lambda c: (c.epoch if c.epoch is not None else -1, c.name))


def trial_seed(seed: int, checkpoint: str, case: int, trial: int) -> int:
    """A seed for (checkpoint, case, trial) that fits torch and numpy (31 bits)."""
    return stable_int("trial", seed, checkpoint, case, trial) % (2**31 - 1)


@dataclass(frozen=True)
class TrialSpec:
    """Everything a trial runner needs to run one attempt of one trial."""

    key: TrialKey
    checkpoint: CheckpointInfo
    seed: int
    attempt: int
    record_dir: str


@dataclass
class RolloutResult:
    """What happened in a trial: the success predicate (None on hardware) and a JSON summary."""

    success: bool | None
    summary: dict[str, Any] = field(default_factory=dict)


class TrialRunner(Protocol):
    def __call__(self, spec: TrialSpec) -> RolloutResult: ...


@runtime_checkable
class ParallelTrialRunner(Protocol):
    """Runs several trials at once (eval/parallel.py's worker pool) and hands their rollouts back in the
    order of `specs`, drawing each spec only when it can start."""

    def run_in_order(self, specs: Iterable[TrialSpec]) -> Iterator[tuple[TrialSpec, RolloutResult]]: ...


def rollouts_in_order(run_trial: TrialRunner | ParallelTrialRunner,
                      specs: Iterable[TrialSpec]) -> Iterator[tuple[TrialSpec, RolloutResult]]:
    """Each spec with its rollout, in the order of `specs`: several at once with a `ParallelTrialRunner`,
    else one at a time (each spec drawn after the previous trial was handed back)."""
    if isinstance(run_trial, ParallelTrialRunner):
        return run_trial.run_in_order(specs)
    return ((spec, run_trial(spec)) for spec in specs)


def trial_dir(eval_dir: str, key: TrialKey, attempt: int) -> str:
    return os.path.join(eval_dir, "trials", key.checkpoint, f"case_{key.case:02d}",
                        f"trial_{key.trial:02d}", f"attempt_{attempt}")


def plan(checkpoints: Sequence[CheckpointInfo], cases: Iterable[int], n_trials: int) -> list[TrialKey]:
    """All trials in the order they run: checkpoint-major, then trial round, then case."""
    if n_trials < 1:
        raise ValueError(f"n_trials must be at least 1, got {n_trials}")
    cases = list(cases)
    if not cases:
        raise ValueError("cases is empty: nothing to evaluate")
    return [TrialKey(c.name, case, t) for c in checkpoints for t in range(n_trials) for case in cases]


def planned_seeds(checkpoints: Sequence[CheckpointInfo], cases: Iterable[int], n_trials: int,
                  seed: int) -> dict[TrialKey, int]:
    """The seed every planned trial runs with."""
    return {k: trial_seed(seed, k.checkpoint, k.case, k.trial) for k in plan(checkpoints, cases, n_trials)}


def run_sweep(checkpoints: Sequence[CheckpointInfo], cases: Iterable[int], n_trials: int, *,
              store: VoteStore, ballot: Ballot | PanelBallot, run_trial: TrialRunner | ParallelTrialRunner,
              eval_dir: str, seed: int = 0, progress: bool = True) -> VPRTable:
    """Run every trial that is not complete yet; each vote is committed as it is cast.

    A ``Ballot`` is asked for each evaluator's vote in turn and the sweep stores it. A ``PanelBallot``
    (ballot=web) collects the whole panel's votes on a trial into the store itself, and returns when
    the trial is closed; with one, a trial whose rollout was recorded resumes with the votes cast on
    it so far instead of running again. Trials start (``begin_trial``) in plan order as the runner
    draws them, and their rollouts and votes are stored in that order, also where a
    ``ParallelTrialRunner`` runs several at once: the store is the same as one trial at a time makes.
    """
    seeds = planned_seeds(checkpoints, cases, n_trials, seed)
    keys = list(seeds)
    by_name = {c.name: c for c in checkpoints}
    done = store.complete_keys()
    pending = [k for k in keys if k not in done]
    bar = tqdm(total=len(keys), initial=len(keys) - len(pending), desc="eval trials", unit="trial",
               disable=not progress, dynamic_ncols=True)
    collect = ballot.collect if isinstance(ballot, PanelBallot) else None

    def vote(key: TrialKey, attempt: int, success: bool | None) -> None:
        for_vote = TrialForVote(key, success, trial_dir(eval_dir, key, attempt))
        if collect:
            collect(for_vote, attempt, store)
        else:
            for evaluator in store.evaluators:
                store.cast_vote(key, attempt, evaluator, ballot.vote(evaluator, for_vote))
        bar.update(1)

    def started() -> Iterator[TrialSpec]:
        """The pending trials to roll out, each begun in the store when the runner draws it."""
        for key in pending:
            bar.set_postfix_str(str(key))
            s = seeds[key]
            attempt = store.open_attempt(key, s) if collect else None
            if attempt is not None:  # a panel ballot resumes the trial its votes were being collected on
                vote(key, attempt, store.rollout(key)["success"])
                continue
            attempt = store.begin_trial(key, s)
            yield TrialSpec(key, by_name[key.checkpoint], s, attempt, trial_dir(eval_dir, key, attempt))

    try:
        for spec, result in rollouts_in_order(run_trial, started()):
            store.record_rollout(spec.key, spec.attempt, result.success, result.summary)
            vote(spec.key, spec.attempt, result.success)
    finally:
        bar.close()
    wanted = set(keys)
    return vpr_table(o for o in store.outcomes() if TrialKey(o.checkpoint, o.case, o.trial) in wanted)


def run_heldout(chosen: CheckpointInfo, cases: Iterable[int], n_trials: int, *, sweep_seeds: Collection[int],
                store: VoteStore, ballot: Ballot | PanelBallot, run_trial: TrialRunner | ParallelTrialRunner,
                eval_dir: str, seed: int = 0, progress: bool = True) -> VPRTable:
    """Evaluate the checkpoint the sweep chose again: ``n_trials`` new trials per case, resumable.

    The trials are stored under '<name>@heldout' (so they never mix with, nor compete with, the
    sweep's) and seeded from ``seed + HELDOUT_SEED_OFFSET``; none may reuse a seed of
    ``sweep_seeds`` (the sweep's, ``planned_seeds``), else it would repeat a sweep trial.
    """
    heldout = heldout_checkpoint(chosen)
    cases = list(cases)
    heldout_seed = seed + HELDOUT_SEED_OFFSET
    reused = set(planned_seeds([heldout], cases, n_trials, heldout_seed).values()) & set(sweep_seeds)
    if reused:
        raise ValueError(f"held-out trials of {heldout.name} would reuse the sweep's trial seeds {sorted(reused)}; "
                         f"choose another seed= (now {seed})")
    return run_sweep([heldout], cases, n_trials, store=store, ballot=ballot, run_trial=run_trial,
                     eval_dir=eval_dir, seed=heldout_seed, progress=progress)
