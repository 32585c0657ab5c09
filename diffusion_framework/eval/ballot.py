"""Ballots: how an evaluator's vote on one trial is obtained.

- ``TerminalBallot`` (hardware): each evaluator in turn types y/n; the key is not echoed and
  nobody's vote is shown, so the next evaluator cannot see it.
- ``SimBallot`` (simulation): a panel of simulated evaluators who judge from the task's
  success predicate and err with their own probability. Every vote comes from a random
  stream seeded by (ballot seed, evaluator, trial), so a resumed evaluation casts exactly
  the votes an uninterrupted one would.
- ``WebBallot`` (``web_ballot.py``; hardware or sim): every evaluator votes on their own phone, on a
  page served from this machine; it is a ``PanelBallot``, collecting the whole panel's votes itself.
"""
from __future__ import annotations

import getpass
import hashlib
import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, Protocol, Sequence, runtime_checkable

from hydra.utils import instantiate

import numpy as np

from diffusion_framework.eval.votes import TrialKey, VoteStore


@dataclass(frozen=True)
class TrialForVote:
    """What an evaluator is asked about: which trial, and (sim only) the predicate's verdict."""

    key: TrialKey
    success: bool | None = None
    record_dir: str | None = None


class Ballot(Protocol):
    name: str  # shown in the report: sim, terminal

    def vote(self, evaluator: str, trial: TrialForVote) -> bool: ...


@runtime_checkable
class PanelBallot(Protocol):
    """A ballot that gathers the whole panel's votes on a trial itself, writing each into the store as it
    arrives (ballot=web: the evaluators vote at once, each on their own phone, not in turn)."""

    name: str

    def open(self, store: VoteStore) -> None: ...  # ready to collect into `store` (web: the server starts)

    def collect(self, trial: TrialForVote, attempt: int, store: VoteStore) -> None: ...  # returns once closed

    def close(self) -> None: ...


@contextmanager
def ballot_session(ballot: Ballot | PanelBallot, store: VoteStore) -> Iterator[Ballot | PanelBallot]:
    """`ballot`, ready for an evaluation into `store`: a PanelBallot is opened before the first trial
    (web: the evaluators get their links while the robot runs) and closed after the last."""
    if not isinstance(ballot, PanelBallot):
        yield ballot
        return
    ballot.open(store)
    try:
        yield ballot
    finally:
        ballot.close()


def stable_int(*parts: object) -> int:
    """A 64-bit integer from the parts, identical across processes (unlike ``hash``)."""
    digest = hashlib.sha256("\x1f".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "little")


class SimBallot:
    """Simulated evaluators: the truth is the success predicate, flipped with each one's error rate."""

    name = "sim"

    def __init__(self, evaluators: Sequence[str], *, error_rate: float, error_rates: Mapping[str, float],
                 seed: int) -> None:
        rates = {e: float(error_rate) for e in evaluators}
        unknown = set(error_rates or {}) - set(rates)
        if unknown:
            raise ValueError(f"SimBallot: error_rates names unknown evaluators {sorted(unknown)}; "
                             f"the panel is {list(evaluators)}")
        rates.update({e: float(r) for e, r in (error_rates or {}).items()})
        bad = {e: r for e, r in rates.items() if not 0.0 <= r <= 1.0}
        if bad:
            raise ValueError(f"SimBallot: error rates must lie in [0, 1], got {bad}")
        self.error_rates = rates
        self.seed = int(seed)

    def vote(self, evaluator: str, trial: TrialForVote) -> bool:
        if evaluator not in self.error_rates:
            raise KeyError(f"SimBallot: {evaluator!r} is not on the panel {list(self.error_rates)}")
        if trial.success is None:
            raise ValueError(f"SimBallot: {trial.key} has no success predicate verdict; "
                             "the simulated ballot needs the sim env (use ballot=terminal on hardware)")
        k = trial.key
        rng = np.random.default_rng(stable_int(self.seed, evaluator, k.checkpoint, k.case, k.trial))
        mistaken = rng.random() < self.error_rates[evaluator]
        return bool(trial.success) != bool(mistaken)


YES = {"y", "yes", "1", "+", "p"}
NO = {"n", "no", "0", "-", "f"}
CLEAR = "\033[2J\033[H"


class TerminalBallot:
    """People at the robot vote in turn; typed keys are hidden and no vote is ever displayed."""

    name = "terminal"

    def __init__(self, evaluators: Sequence[str], *, clear_screen: bool, prompt: Callable[[str], str] = getpass.getpass,
                 show: Callable[[str], Any] | None = None) -> None:
        self.evaluators = list(evaluators)
        self.prompt = prompt
        self.show = show or (lambda text: sys.stderr.write(text + "\n"))
        self.clear_screen = clear_screen

    def vote(self, evaluator: str, trial: TrialForVote) -> bool:
        if evaluator not in self.evaluators:
            raise KeyError(f"TerminalBallot: {evaluator!r} is not on the panel {self.evaluators}")
        if self.clear_screen:
            self.show(CLEAR)
        recording = f" (recording: {trial.record_dir})" if trial.record_dir else ""
        self.show(f"{trial.key}{recording}: {evaluator}, did the robot complete the task? "
                  "Type y (success) or n (failure) and Enter; the key is not shown.")
        while True:
            answer = self.prompt(f"{evaluator} [y/n]: ").strip().lower()
            if answer in YES or answer in NO:
                break
            self.show(f"{answer!r} is not a vote; type y or n.")
        self.show(f"Thank you, {evaluator}. Vote recorded; please hand over to the next evaluator.")
        return answer in YES


@dataclass
class SimBallotConfig:
    """ballot=sim: each simulated evaluator votes against the predicate with `error_rate` (per-evaluator
    overrides in `error_rates`, e.g. {evaluator_3: 0.2}); votes are seeded by (`seed`, evaluator, trial)."""

    _target_: str = "diffusion_framework.eval.ballot.SimBallot"
    error_rate: float = 0.05
    error_rates: dict[str, float] = field(default_factory=dict)
    seed: int = 0


@dataclass
class TerminalBallotConfig:
    """ballot=terminal: each evaluator in turn types y/n; `clear_screen` before each turn."""

    _target_: str = "diffusion_framework.eval.ballot.TerminalBallot"
    clear_screen: bool = True


@dataclass
class WebBallotConfig:
    """ballot=web: a page per evaluator served on `host`:`port` (0: any free port; host 0.0.0.0 to reach
    it from phones on the network, whose links then name `link_host`, by default this machine's address).
    The page polls the server every `poll_interval_s` (at most `max_poll_interval_s`); in the sim
    `show_video` shows the trial's video."""

    _target_: str = "diffusion_framework.eval.web_ballot.WebBallot"
    host: str = "127.0.0.1"
    port: int = 8765
    link_host: str | None = None
    poll_interval_s: float = 1.0
    show_video: bool = True
    max_poll_interval_s = 60.0  # no annotation: a constant, not a setting

    def __post_init__(self) -> None:
        if not 0 <= int(self.port) <= 65535:
            raise ValueError(f"ballot.port must be 0 (any free port) or in 1..65535, got {self.port!r}")
        poll = self.poll_interval_s
        if isinstance(poll, bool) or not isinstance(poll, (int, float)) or not 0 < poll <= self.max_poll_interval_s:
            raise ValueError(f"ballot.poll_interval_s must be a finite number of seconds in "
                             f"(0, {self.max_poll_interval_s:g}], got {poll!r}")


SERVING_KEYS = ("host", "port", "link_host", "poll_interval_s")  # where the web ballot serves, not how people vote


def ballot_protocol(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The ballot's config as the vote store records it in the protocol: without `SERVING_KEYS`, so a
    resumed evaluation may serve on another port or address (e.g. after a crash) without being refused."""
    return {k: v for k, v in cfg.items() if k not in SERVING_KEYS}


def make_ballot(cfg, evaluators: Sequence[str]) -> Ballot | PanelBallot:
    """The ballot `cfg._target_` names (conf/ballot/*.yaml) for this panel of evaluators."""
    if "_target_" not in cfg:
        raise ValueError(f"ballot config: no _target_ (compose it from conf/ballot/, e.g. ballot=sim); got {dict(cfg)}")
    return instantiate(cfg, _convert_="object", _partial_=True)(list(evaluators))
