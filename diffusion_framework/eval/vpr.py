"""Voting Positive Rate: a trial counts only if every evaluator voted positive.

VPR = positive trials / trials, reported per checkpoint, per (checkpoint, case) and overall,
each with a Wilson score interval, because a case is typically five trials: 4/5 is
"somewhere between 0.38 and 0.96", not "0.8".
"""
from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from typing import Hashable, Iterable, Mapping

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

    def as_dict(self) -> dict:
        lo, hi = self.interval
        return {"vpr": self.value, "ci_low": lo, "ci_high": hi, "positives": self.positives, "n": self.n}


@dataclass(frozen=True)
class TrialOutcome:
    """One complete trial: where it ran and how every evaluator voted."""

    checkpoint: str
    case: int
    trial: int
    votes: Mapping[str, bool]

    @property
    def positive(self) -> bool:
        return trial_positive(self.votes)


@dataclass(frozen=True)
class VPRTable:
    """VPR per (checkpoint, case), per checkpoint and overall."""

    per_case: dict[tuple[str, int], Rate]
    per_checkpoint: dict[str, Rate]
    overall: Rate | None

    @property
    def checkpoints(self) -> list[str]:
        return list(self.per_checkpoint)

    @property
    def cases(self) -> list[int]:
        return sorted({case for _, case in self.per_case})


def _rates(groups: Mapping[Hashable, list[bool]]) -> dict:
    return {key: Rate(sum(flags), len(flags)) for key, flags in groups.items()}


def vpr_table(outcomes: Iterable[TrialOutcome]) -> VPRTable:
    """Aggregate complete trials; checkpoints keep their first-seen order."""
    by_case: dict[tuple[str, int], list[bool]] = defaultdict(list)
    by_ckpt: dict[str, list[bool]] = defaultdict(list)
    everything: list[bool] = []
    for outcome in outcomes:
        flag = outcome.positive
        by_case[(outcome.checkpoint, outcome.case)].append(flag)
        by_ckpt[outcome.checkpoint].append(flag)
        everything.append(flag)
    overall = Rate(sum(everything), len(everything)) if everything else None
    return VPRTable(per_case=_rates(by_case), per_checkpoint=_rates(by_ckpt), overall=overall)
