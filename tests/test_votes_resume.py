"""The SQLite vote store and resuming an evaluation killed at random moments."""
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from contextlib import closing

import numpy as np
import pytest
from helpers_eval import eval_overrides, shared_tiny_run

from diffusion_framework.eval.votes import TrialKey, VoteStore, VoteStoreError

PANEL = ["ann", "bob", "cy", "dee"]
KEY = TrialKey("epoch=0050", 1, 2)


def _store(tmp_path, panel=PANEL, **protocol):
    return VoteStore(tmp_path / "eval" / "votes.sqlite", panel, protocol or {"seed": 0})


def _run_trial(store, key, votes, seed=11):
    attempt = store.begin_trial(key, seed)
    store.record_rollout(key, attempt, success=all(votes), summary={"n_steps": 3})
    for evaluator, vote in zip(store.evaluators, votes):
        store.cast_vote(key, attempt, evaluator, vote)
    return attempt


def test_votes_are_durable_and_a_complete_trial_counts_once(tmp_path):
    store = _store(tmp_path)
    _run_trial(store, KEY, [True, True, False, True])
    store.close()
    reopened = _store(tmp_path)                        # another process after a restart
    assert reopened.is_complete(KEY)
    [outcome] = reopened.outcomes()
    assert outcome.votes == {"ann": True, "bob": True, "cy": False, "dee": True} and not outcome.positive
    assert reopened.rollout(KEY) == {"success": False, "n_steps": 3}
    with pytest.raises(VoteStoreError, match="already complete"):
        reopened.begin_trial(KEY, 11)


def test_duplicates_are_impossible(tmp_path):
    store = _store(tmp_path)
    attempt = store.begin_trial(KEY, 11)
    with pytest.raises(VoteStoreError, match="before its rollout"):
        store.cast_vote(KEY, attempt, "ann", True)
    store.record_rollout(KEY, attempt, True, {})
    with pytest.raises(VoteStoreError, match="already recorded"):
        store.record_rollout(KEY, attempt, True, {})
    store.cast_vote(KEY, attempt, "ann", True)
    with pytest.raises(VoteStoreError, match="ann already voted"):
        store.cast_vote(KEY, attempt, "ann", False)
    with pytest.raises(VoteStoreError, match="unknown evaluator 'zed'"):
        store.cast_vote(KEY, attempt, "zed", True)
    # Even bypassing the API, the schema refuses a second row for the same vote or trial.
    with closing(sqlite3.connect(store.path)) as db:
        with pytest.raises(sqlite3.IntegrityError):
            db.execute("INSERT INTO votes (trial_id, attempt, evaluator, vote, cast_at) "
                       "SELECT trial_id, attempt, evaluator, vote, cast_at FROM votes")
        with pytest.raises(sqlite3.IntegrityError):
            db.execute("INSERT INTO trials (checkpoint, case_idx, trial_idx, seed, attempt, started_at) "
                       "VALUES ('epoch=0050', 1, 2, 11, 1, 0)")


def test_incomplete_trial_reruns_as_new_attempt_and_old_votes_stop_counting(tmp_path):
    store = _store(tmp_path)
    first = store.begin_trial(KEY, 11)
    store.record_rollout(KEY, first, True, {"attempt": 1})
    store.cast_vote(KEY, first, "ann", False)
    store.cast_vote(KEY, first, "bob", False)      # ... and the process dies here
    assert not store.is_complete(KEY) and store.outcomes() == []
    second = store.begin_trial(KEY, 11)
    assert second == first + 1
    with pytest.raises(VoteStoreError, match="superseded"):
        store.cast_vote(KEY, first, "cy", True)
    assert store.rollout(KEY) is None                  # the new attempt has not run yet
    store.record_rollout(KEY, second, True, {"attempt": 2})
    for evaluator in PANEL:
        store.cast_vote(KEY, second, evaluator, True)
    [outcome] = store.outcomes()
    assert outcome.positive and len(outcome.votes) == 4
    assert store.counted_votes() == [("epoch=0050", 1, 2, e, True) for e in PANEL]
    # The abandoned attempt's votes are kept for the record, not deleted.
    with closing(sqlite3.connect(store.path)) as db:
        assert db.execute("SELECT COUNT(*) FROM votes").fetchone()[0] == 6


def test_resume_with_another_protocol_is_refused(tmp_path):
    _store(tmp_path, seed=0).close()
    with pytest.raises(VoteStoreError, match="seed: stored 0 vs now 1"):
        _store(tmp_path, seed=1)
    with pytest.raises(VoteStoreError, match="evaluators"):
        _store(tmp_path, panel=PANEL[:3], seed=0)
    store = _store(tmp_path, seed=0)
    store.begin_trial(KEY, 11)
    with pytest.raises(VoteStoreError, match="seed 11, now 12"):
        store.begin_trial(KEY, 12)


@pytest.mark.parametrize("panel", [[], ["ann", "ann"]])
def test_bad_panels(tmp_path, panel):
    with pytest.raises(ValueError, match="evaluators"):
        VoteStore(tmp_path / "v.sqlite", panel)


# ---- a real evaluation (tiny checkpoints, sim env, sim ballot) killed at random moments ----------
def _db_state(path):
    """(complete trials, started-but-incomplete trials) of an eval's votes.sqlite, read-only."""
    if not os.path.exists(path):
        return 0, 0
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)
    try:
        rows = db.execute("SELECT (SELECT COUNT(*) FROM votes v WHERE v.trial_id=t.id AND v.attempt=t.attempt)"
                          " FROM trials t").fetchall()
    except sqlite3.OperationalError:  # schema not written yet
        return 0, 0
    finally:
        db.close()
    return sum(n == len(PANEL) for (n,) in rows), sum(n < len(PANEL) for (n,) in rows)


def _eval_cmd(repo_root, run_dir, eval_dir):
    overrides = eval_overrides(run_dir, eval_dir, **{"rollout.time_limit_s": 2.5,
                                                     "evaluators": "[" + ",".join(PANEL) + "]"})
    return [sys.executable, os.path.join(repo_root, "eval_real.py"), *overrides]


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": "osmesa"}


@pytest.mark.slow
def test_killed_evaluation_resumes_to_the_uninterrupted_result(tmp_path, tmp_path_factory, repo_root):
    run_dir = shared_tiny_run(tmp_path_factory)
    total = 2 * 2 * 2   # checkpoints x cases x trials
    clean_dir, killed_dir = str(tmp_path / "clean"), str(tmp_path / "killed")
    subprocess.run(_eval_cmd(repo_root, run_dir, clean_dir), cwd=repo_root, env=_env(), check=True,
                   capture_output=True, timeout=300)
    rng = np.random.default_rng(2)
    db_path = os.path.join(killed_dir, "votes.sqlite")
    kills = []
    for _ in range(3):
        done_before, _ = _db_state(db_path)
        if done_before == total:
            break
        target = int(rng.integers(done_before, total))         # kill once this many trials are complete ...
        delay = float(rng.uniform(0.0, 0.4))                    # ... plus a random moment later
        proc = subprocess.Popen(_eval_cmd(repo_root, run_dir, killed_dir), cwd=repo_root, env=_env(),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while proc.poll() is None and _db_state(db_path)[0] < target:
                time.sleep(0.01)
            while proc.poll() is None and _db_state(db_path)[1] == 0:
                time.sleep(0.01)                                 # until a trial is under way
            time.sleep(delay)
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.wait(timeout=60)
        kills.append((target, delay, _db_state(db_path)))
    assert any(0 < done < total for _, _, (done, _) in kills), f"no kill landed mid-evaluation: {kills}"
    subprocess.run(_eval_cmd(repo_root, run_dir, killed_dir), cwd=repo_root, env=_env(), check=True,
                   capture_output=True, timeout=300)

    with closing(sqlite3.connect(db_path)) as db:  # reopened below with exactly the stored protocol
        panel_protocol = {k: json.loads(v) for k, v in db.execute("SELECT key, value FROM meta") if k != "evaluators"}
        n_counted = db.execute("SELECT COUNT(*) FROM votes v JOIN trials t ON v.trial_id=t.id AND v.attempt=t.attempt"
                               ).fetchone()[0]
        max_attempt = db.execute("SELECT MAX(attempt) FROM trials").fetchone()[0]
    resumed = VoteStore(db_path, PANEL, panel_protocol)
    clean = VoteStore(os.path.join(clean_dir, "votes.sqlite"), PANEL, panel_protocol)
    assert n_counted == total * len(PANEL)                    # no vote counted twice, none missing
    assert len(resumed.outcomes()) == total
    assert resumed.counted_votes() == clean.counted_votes()
    assert len({v[3] for v in clean.counted_votes()}) == len(PANEL)
    keys = sorted(resumed.complete_keys())
    strip = ("episode", "inference_ms_mean", "inference_ms_max")  # episode indices differ (the killed run's
    # buffer holds abandoned attempts too); inference times are wall-clock measurements
    assert [{k: v for k, v in resumed.rollout(key).items() if k not in strip} for key in keys] == \
           [{k: v for k, v in clean.rollout(key).items() if k not in strip} for key in keys]
    with open(os.path.join(killed_dir, "summary.json")) as f:
        killed_summary = json.load(f)
    with open(os.path.join(clean_dir, "summary.json")) as f:
        clean_summary = json.load(f)
    assert killed_summary["checkpoints"] == clean_summary["checkpoints"]
    assert max_attempt >= 2, f"no kill interrupted a trial under way: {kills}"
    resumed.close()
    clean.close()
