"""Voting Positive Rate: a trial counts only if every evaluator voted positive.

VPR = positive trials / trials, reported per checkpoint, per (checkpoint, case) and overall,
each with a Wilson score interval, because a case is typically five trials: 4/5 is
"somewhere between 0.38 and 0.96", not "0.8". In simulation each trial also has the task's
success predicate's verdict; its rate ("true success") is reported beside the VPR, which
stays the score (the simulated evaluators err, as people do).
"""
from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Callable, Hashable, Iterable, Mapping

Z_95 = 1.959963984540054  # two-sided 95% standard normal quantile


def trial_positive(votes: Mapping[str, bool] | Iterable[bool]) -> bool:
    """The all-positive rule: True only if there is at least one vote and all are positive."""
    values = list(votes.values()) if isinstance(votes, Mapping) else list(votes)
    if not values:
        raise ValueError("trial_positive: a trial needs at least one vote, got none")
    return all(bool(v) for v in values)


def wilson_interval(positives: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion positives/n."""
    if n <= 0:
        raise ValueError(f"wilson_interval: n must be positive, got n={n}")
    if not 0 <= positives <= n:
        raise ValueError(f"wilson_interval: positives must be in [0, n={n}], got {positives}")
    p = positives / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    # 0/n and n/n end exactly at 0 and 1 (the formula leaves rounding noise there).
    lo = 0.0 if positives == 0 else max(0.0, centre - half)
    hi = 1.0 if positives == n else min(1.0, centre + half)
    return lo, hi


@dataclass(frozen=True)
class Rate:
    """positives out of n with its Wilson 95% interval."""

    positives: int
    n: int

    @property
    def value(self) -> float:
        return self.positives / self.n

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.positives, self.n)

    def __str__(self) -> str:
        lo, hi = self.interval
        return f"{self.value:.2f} [{lo:.2f}, {hi:.2f}] (n={self.n})"

    def as_dict(self, value_key: str = "vpr") -> dict:
        """The rate under ``value_key`` ("vpr"; "success" for the predicate's rate), its interval and counts."""
        lo, hi = self.interval
        return {value_key: self.value, "ci_low": lo, "ci_high": hi, "positives": self.positives, "n": self.n}


@dataclass(frozen=True)
class TrialOutcome:
    """One complete trial: where it ran, how every evaluator voted and (sim) the predicate's verdict."""

    checkpoint: str
    case: int
    trial: int
    votes: Mapping[str, bool]
    success: bool | None = None   # the task's success predicate; None on hardware

    @property
    def positive(self) -> bool:
        return trial_positive(self.votes)


@dataclass(frozen=True)
class VPRTable:
    """VPR per (checkpoint, case), per checkpoint and overall; beside it the predicate's success rate.

    A success rate exists only for groups whose every trial has a known verdict (sim); on
    hardware the ``success_*`` fields are empty / None.
    """

    per_case: dict[tuple[str, int], Rate]
    per_checkpoint: dict[str, Rate]
    overall: Rate | None
    success_per_case: dict[tuple[str, int], Rate] = field(default_factory=dict)
    success_per_checkpoint: dict[str, Rate] = field(default_factory=dict)
    success_overall: Rate | None = None

    @property
    def checkpoints(self) -> list[str]:
        return list(self.per_checkpoint)

    @property
    def cases(self) -> list[int]:
        return sorted({case for _, case in self.per_case})

    def vpr(self, checkpoint: str, case: int | None = None) -> Rate | None:
        """The VPR of a checkpoint, or of one of its cases; None where it has no complete trial."""
        return self.per_checkpoint.get(checkpoint) if case is None else self.per_case.get((checkpoint, case))

    def success(self, checkpoint: str, case: int | None = None) -> Rate | None:
        """The predicate's success rate likewise; None also where a verdict is unknown (hardware)."""
        if case is None:
            return self.success_per_checkpoint.get(checkpoint)
        return self.success_per_case.get((checkpoint, case))


def _rate(flags: list[bool | None]) -> Rate | None:
    """The rate of a group of trials; None if it is empty or a verdict in it is unknown."""
    if not flags or any(f is None for f in flags):
        return None
    return Rate(sum(flags), len(flags))


def _known_rates(groups: Mapping[Hashable, list[bool | None]]) -> dict:
    """The rate of every group whose verdicts are all known, in the groups' order."""
    rates = {key: _rate(flags) for key, flags in groups.items()}
    return {key: rate for key, rate in rates.items() if rate is not None}


def _grouped(outcomes: list[TrialOutcome],
             flag: Callable[[TrialOutcome], bool | None]) -> tuple[dict, dict, Rate | None]:
    """Rates of ``flag`` per (checkpoint, case), per checkpoint (first-seen order) and overall."""
    by_case: dict[tuple[str, int], list] = defaultdict(list)
    by_ckpt: dict[str, list] = defaultdict(list)
    everything = []
    for outcome in outcomes:
        value = flag(outcome)
        by_case[(outcome.checkpoint, outcome.case)].append(value)
        by_ckpt[outcome.checkpoint].append(value)
        everything.append(value)
    return _known_rates(by_case), _known_rates(by_ckpt), _rate(everything)


def vpr_table(outcomes: Iterable[TrialOutcome]) -> VPRTable:
    """Aggregate complete trials: the VPR and the predicate's success rate; checkpoints keep their first-seen order."""
    outcomes = list(outcomes)
    per_case, per_checkpoint, overall = _grouped(outcomes, lambda o: o.positive)
    success_case, success_ckpt, success_overall = _grouped(outcomes, lambda o: o.success)
    return VPRTable(per_case=per_case, per_checkpoint=per_checkpoint, overall=overall,
                    success_per_case=success_case, success_per_checkpoint=success_ckpt,
                    success_overall=success_overall)
