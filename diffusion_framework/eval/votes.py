"""SQLite store of an evaluation: trials, their rollouts and every vote, committed as cast.

Layout (one file, ``votes.sqlite`` in the eval dir):
- ``meta``: the evaluation protocol (evaluators, seed, ballot, ...) fixed at creation; a
  resume with a different protocol is refused instead of silently mixing results.
- ``trials``: one row per (checkpoint, case, trial) with its seed and current ``attempt``.
- ``rollouts``: one row per (trial, attempt) once the robot finished that attempt.
- ``votes``: one row per (trial, attempt, evaluator): the vote that counts.
- ``vote_changes``: one row per change of a vote before its trial closed (ballot=web lets an
  evaluator correct a vote until the whole panel has voted); the ``votes`` row holds the last one.
  Added after the first files were written: an older file gains the (empty) table when opened.

A trial is complete (closed) when every evaluator voted on its current attempt. A trial that was
started but not completed (the process died during the rollout or between two votes) is
re-run as a new attempt: its earlier partial votes stay in the file for the record but no
longer count, so a vote is never counted twice. UNIQUE constraints make duplicates
impossible even through a bug. A ballot that collects the panel's votes itself (ballot=web)
instead resumes an attempt whose rollout was recorded (``open_attempt``): the votes cast on it
before the crash keep counting.

One connection serves every thread (the web ballot's request handlers cast votes while the sweep
reads): it is opened with ``check_same_thread=False`` and every use of it holds one lock.
"""
from __future__ import annotations

import json
import os
import functools
import sqlite3
import stat
import threading
import time
from contextlib import closing, contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Sequence, TypeVar

from diffusion_framework.eval.vpr import TrialOutcome

FILENAME = "votes.sqlite"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS trials (
    id         INTEGER PRIMARY KEY,
    checkpoint TEXT    NOT NULL,
    case_idx   INTEGER NOT NULL,
    trial_idx  INTEGER NOT NULL,
    seed       INTEGER NOT NULL,
    attempt    INTEGER NOT NULL CHECK (attempt >= 1),
    started_at REAL    NOT NULL,
    UNIQUE (checkpoint, case_idx, trial_idx)
);
CREATE TABLE IF NOT EXISTS rollouts (
    trial_id    INTEGER NOT NULL REFERENCES trials(id),
    attempt     INTEGER NOT NULL,
    success     INTEGER CHECK (success IN (0, 1)),
    summary     TEXT    NOT NULL,
    finished_at REAL    NOT NULL,
    UNIQUE (trial_id, attempt)
);
CREATE TABLE IF NOT EXISTS votes (
    id        INTEGER PRIMARY KEY,
    trial_id  INTEGER NOT NULL REFERENCES trials(id),
    attempt   INTEGER NOT NULL,
    evaluator TEXT    NOT NULL,
    vote      INTEGER NOT NULL CHECK (vote IN (0, 1)),
    cast_at   REAL    NOT NULL,
    UNIQUE (trial_id, attempt, evaluator)
);
CREATE TABLE IF NOT EXISTS vote_changes (
    vote_id    INTEGER NOT NULL REFERENCES votes(id),
    previous   INTEGER NOT NULL CHECK (previous IN (0, 1)),
    vote       INTEGER NOT NULL CHECK (vote IN (0, 1)),
    changed_at REAL    NOT NULL
);
"""

_Method = TypeVar("_Method", bound=Callable[..., Any])
SQLITE_SIBLINGS = ("-wal", "-shm", "-journal")


def make_private(path: str) -> None:
    """Create the file `path` if missing, readable and writable by its owner only whatever the umask, and
    take group and other permissions off it and its SQLite siblings (which SQLite creates with the
    file's own mode) where an older run left them."""
    os.close(os.open(path, os.O_RDWR | os.O_CREAT, 0o600))
    for name in (path, *(path + suffix for suffix in SQLITE_SIBLINGS)):
        if os.path.exists(name) and stat.S_IMODE(os.stat(name).st_mode) & 0o077:
            os.chmod(name, 0o600)


def _serialized(method: _Method) -> _Method:
    """Run a VoteStore method holding the store's lock: its one connection is shared by threads."""
    @functools.wraps(method)
    def locked(self: "VoteStore", *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            return method(self, *args, **kwargs)
    return locked  # type: ignore[return-value]


class VoteStoreError(ValueError):
    """An operation that would make the stored evaluation inconsistent."""


@dataclass(frozen=True, order=True)
class TrialKey:
    """Where a trial runs: checkpoint name, case index, trial index within the case."""

    checkpoint: str
    case: int
    trial: int

    def __str__(self) -> str:
        return f"{self.checkpoint} case {self.case} trial {self.trial}"


def stored_protocol(path: str | os.PathLike) -> dict[str, Any] | None:
    """The protocol an existing vote store fixed (its evaluators included), or None where there is none yet."""
    if not os.path.exists(path):
        return None
    with closing(sqlite3.connect(os.fspath(path))) as db:
        try:
            rows = db.execute("SELECT key, value FROM meta").fetchall()
        except sqlite3.OperationalError:  # created, never written: no tables yet
            return None
    return {k: json.loads(v) for k, v in rows} or None


class VoteStore:
    """Durable record of one evaluation; safe to kill at any moment and reopen."""

    def __init__(self, path: str | os.PathLike, evaluators: Sequence[str],
                 protocol: Mapping[str, Any] | None = None) -> None:
        if not evaluators:
            raise ValueError(f"VoteStore({path}): evaluators must name at least one evaluator")
        if len(set(evaluators)) != len(evaluators):
            raise ValueError(f"VoteStore({path}): evaluators must be distinct, got {list(evaluators)}")
        self.path = os.fspath(path)
        self.evaluators = tuple(str(e) for e in evaluators)
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        self._lock = threading.RLock()
        make_private(self.path)  # votes and evaluators' names: the owner's only
        self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)  # explicit transactions
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        with self._transaction() as db:
            for statement in filter(str.strip, _SCHEMA.split(";")):
                db.execute(statement)
        self._check_protocol({"evaluators": list(self.evaluators), **dict(protocol or {})})

    # -- housekeeping -------------------------------------------------------------------
    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def _check_protocol(self, protocol: Mapping[str, Any]) -> None:
        wanted = {k: json.dumps(v, sort_keys=True) for k, v in protocol.items()}
        with self._transaction() as db:
            stored = dict(db.execute("SELECT key, value FROM meta").fetchall())
            if not stored:
                db.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", wanted.items())
                return
        differing = {k: (stored.get(k), v) for k, v in wanted.items() if stored.get(k) != v}
        differing.update({k: (v, None) for k, v in stored.items() if k not in wanted})
        if differing:
            lines = ", ".join(f"{k}: stored {old} vs now {new}" for k, (old, new) in sorted(differing.items()))
            raise VoteStoreError(
                f"{self.path} holds an evaluation with a different protocol ({lines}); "
                "resume with the same settings or use another eval dir")

    @_serialized
    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> "VoteStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- trials ---------------------------------------------------------------------------
    def _trial_row(self, key: TrialKey) -> tuple[int, int, int] | None:
        return self._db.execute(
            "SELECT id, seed, attempt FROM trials WHERE checkpoint=? AND case_idx=? AND trial_idx=?",
            (key.checkpoint, key.case, key.trial)).fetchone()

    def _n_votes(self, trial_id: int, attempt: int) -> int:
        return self._db.execute("SELECT COUNT(*) FROM votes WHERE trial_id=? AND attempt=?",
                                (trial_id, attempt)).fetchone()[0]

    @_serialized
    def is_complete(self, key: TrialKey) -> bool:
        row = self._trial_row(key)
        return row is not None and self._n_votes(row[0], row[2]) == len(self.evaluators)

    @_serialized
    def begin_trial(self, key: TrialKey, seed: int) -> int:
        """Start (or restart) a trial; returns the attempt number the rollout and votes belong to."""
        with self._transaction() as db:
            row = self._trial_row(key)
            if row is None:
                db.execute("INSERT INTO trials (checkpoint, case_idx, trial_idx, seed, attempt, started_at)"
                           " VALUES (?, ?, ?, ?, 1, ?)", (key.checkpoint, key.case, key.trial, seed, time.time()))
                return 1
            trial_id, stored_seed, attempt = row
            if stored_seed != seed:
                raise VoteStoreError(f"{self.path}: {key} was started with seed {stored_seed}, now {seed}")
            if self._n_votes(trial_id, attempt) == len(self.evaluators):
                raise VoteStoreError(f"{self.path}: {key} is already complete; it must not run again")
            db.execute("UPDATE trials SET attempt=?, started_at=? WHERE id=?", (attempt + 1, time.time(), trial_id))
            return attempt + 1

    def _current(self, key: TrialKey, attempt: int) -> int:
        row = self._trial_row(key)
        if row is None:
            raise VoteStoreError(f"{self.path}: {key} was never started (call begin_trial first)")
        if row[2] != attempt:
            raise VoteStoreError(f"{self.path}: {key} attempt {attempt} is superseded by attempt {row[2]}")
        return row[0]

    @_serialized
    def record_rollout(self, key: TrialKey, attempt: int, success: bool | None, summary: Mapping[str, Any]) -> None:
        """Store what the robot did in this attempt; votes may only follow a recorded rollout."""
        with self._transaction() as db:
            trial_id = self._current(key, attempt)
            try:
                db.execute("INSERT INTO rollouts (trial_id, attempt, success, summary, finished_at)"
                           " VALUES (?, ?, ?, ?, ?)",
                           (trial_id, attempt, None if success is None else int(bool(success)),
                            json.dumps(dict(summary), sort_keys=True), time.time()))
            except sqlite3.IntegrityError as err:
                raise VoteStoreError(f"{self.path}: rollout of {key} attempt {attempt} already recorded") from err

    @_serialized
    def cast_vote(self, key: TrialKey, attempt: int, evaluator: str, vote: bool) -> None:
        """Commit one evaluator's vote on one attempt, immediately and exactly once."""
        with self._transaction():
            self._insert_vote(key, attempt, self._current(key, attempt), evaluator, vote)

    def _insert_vote(self, key: TrialKey, attempt: int, trial_id: int, evaluator: str, vote: bool) -> None:
        if evaluator not in self.evaluators:
            raise VoteStoreError(f"{self.path}: unknown evaluator {evaluator!r}; expected one of {self.evaluators}")
        if self._db.execute("SELECT 1 FROM rollouts WHERE trial_id=? AND attempt=?",
                            (trial_id, attempt)).fetchone() is None:
            raise VoteStoreError(f"{self.path}: vote on {key} attempt {attempt} before its rollout was recorded")
        try:
            self._db.execute("INSERT INTO votes (trial_id, attempt, evaluator, vote, cast_at) VALUES (?, ?, ?, ?, ?)",
                             (trial_id, attempt, evaluator, int(bool(vote)), time.time()))
        except sqlite3.IntegrityError as err:
            raise VoteStoreError(f"{self.path}: {evaluator} already voted on {key} attempt {attempt}") from err

    @_serialized
    def change_vote(self, key: TrialKey, attempt: int, evaluator: str, vote: bool) -> None:
        """Cast the evaluator's vote, or replace the one they cast, while the trial is still open;
        a replaced vote is kept in ``vote_changes``. Refused once every evaluator has voted."""
        with self._transaction() as db:
            trial_id = self._current(key, attempt)
            if self._n_votes(trial_id, attempt) == len(self.evaluators):
                raise VoteStoreError(f"{self.path}: {key} is closed (every evaluator voted); its votes are final")
            row = db.execute("SELECT id, vote FROM votes WHERE trial_id=? AND attempt=? AND evaluator=?",
                             (trial_id, attempt, evaluator)).fetchone()
            if row is None:
                self._insert_vote(key, attempt, trial_id, evaluator, vote)
                return
            vote_id, previous = row
            if previous == int(bool(vote)):
                return
            db.execute("UPDATE votes SET vote=? WHERE id=?", (int(bool(vote)), vote_id))
            db.execute("INSERT INTO vote_changes (vote_id, previous, vote, changed_at) VALUES (?, ?, ?, ?)",
                       (vote_id, previous, int(bool(vote)), time.time()))

    @_serialized
    def votes_of(self, key: TrialKey, attempt: int) -> dict[str, bool]:
        """{evaluator: vote} cast so far on this attempt of the trial."""
        trial_id = self._current(key, attempt)
        return {e: bool(v) for e, v in self._db.execute(
            "SELECT evaluator, vote FROM votes WHERE trial_id=? AND attempt=?", (trial_id, attempt)).fetchall()}

    @_serialized
    def open_attempt(self, key: TrialKey, seed: int) -> int | None:
        """The trial's current attempt if its rollout is recorded but not every evaluator voted on it
        (the votes already cast still count there), else None."""
        row = self._trial_row(key)
        if row is None:
            return None
        trial_id, stored_seed, attempt = row
        if stored_seed != seed:
            raise VoteStoreError(f"{self.path}: {key} was started with seed {stored_seed}, now {seed}")
        recorded = self._db.execute("SELECT 1 FROM rollouts WHERE trial_id=? AND attempt=?",
                                    (trial_id, attempt)).fetchone()
        if recorded is None or self._n_votes(trial_id, attempt) == len(self.evaluators):
            return None
        return attempt

    # -- reading results ----------------------------------------------------------------
    def _complete_rows(self) -> list[tuple]:
        return self._db.execute(
            """SELECT t.id, t.checkpoint, t.case_idx, t.trial_idx, t.attempt, t.seed
               FROM trials t
               WHERE (SELECT COUNT(*) FROM votes v WHERE v.trial_id=t.id AND v.attempt=t.attempt) = ?
               ORDER BY t.id""", (len(self.evaluators),)).fetchall()

    @_serialized
    def complete_keys(self) -> set[TrialKey]:
        return {TrialKey(c, k, t) for _, c, k, t, _, _ in self._complete_rows()}

    @_serialized
    def outcomes(self) -> list[TrialOutcome]:
        """Every complete trial with the votes and the predicate's verdict (None on hardware) of its
        counted attempt, in the order they ran."""
        result = []
        for trial_id, ckpt, case, trial, attempt, _ in self._complete_rows():
            votes = dict(self._db.execute(
                "SELECT evaluator, vote FROM votes WHERE trial_id=? AND attempt=? ORDER BY evaluator",
                (trial_id, attempt)).fetchall())
            (success,) = self._db.execute("SELECT success FROM rollouts WHERE trial_id=? AND attempt=?",
                                          (trial_id, attempt)).fetchone()  # votes imply a recorded rollout
            result.append(TrialOutcome(ckpt, case, trial, {e: bool(v) for e, v in votes.items()},
                                       success=None if success is None else bool(success)))
        return result

    @_serialized
    def rollout(self, key: TrialKey) -> dict[str, Any] | None:
        """The recorded rollout of the trial's current attempt, with its success flag."""
        row = self._trial_row(key)
        if row is None:
            return None
        found = self._db.execute("SELECT success, summary FROM rollouts WHERE trial_id=? AND attempt=?",
                                 (row[0], row[2])).fetchone()
        if found is None:
            return None
        return {"success": None if found[0] is None else bool(found[0]), **json.loads(found[1])}

    @_serialized
    def counted_votes(self) -> list[tuple[str, int, int, str, bool]]:
        """(checkpoint, case, trial, evaluator, vote) of every counted vote, sorted."""
        return sorted((o.checkpoint, o.case, o.trial, e, v) for o in self.outcomes() for e, v in o.votes.items())
