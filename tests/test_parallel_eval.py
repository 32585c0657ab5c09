"""`eval_real.py env=sim workers=N`: trials in worker processes, the same store, episodes and report as serially."""
import json
import os
import sqlite3

import numpy as np
import pytest
from helpers_eval import eval_overrides, shared_tiny_run
from hydra import compose, initialize_config_dir

from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.eval.evaluate import evaluate
from diffusion_framework.eval.votes import VoteStore

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WALL_TIME = {"inference_ms_mean", "inference_ms_max"}  # the only figures of a trial that depend on the machine
QUICK = {"cases": "[0]", "n_trials": 2, "heldout_trials": 1, "rollout.time_limit_s": 0.8}  # 2 x 2 + 1 trials


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return shared_tiny_run(tmp_path_factory)


def _config(run_dir, eval_dir, **extra):
    """The quick evaluation's config; with another `ballot` than sim, without the simulated evaluators' errors."""
    overrides = eval_overrides(run_dir, eval_dir, **{**QUICK, **extra})
    if extra.get("ballot", "sim") != "sim":
        overrides = [o for o in overrides if not o.startswith("ballot.error_rate=")]
    with initialize_config_dir(config_dir=os.path.join(REPO_ROOT, "conf"), version_base="1.3"):
        return compose(config_name="eval_real", overrides=overrides)


@pytest.fixture(scope="module")
def serial(tiny_run, tmp_path_factory):
    """The reference: the quick evaluation with workers=1 (today's path); its eval dir."""
    eval_dir = str(tmp_path_factory.mktemp("serial") / "eval")
    evaluate(_config(tiny_run, eval_dir))
    return eval_dir


def _stored(eval_dir):
    """What the evaluation stored, without timestamps and wall times: the votes and rollouts rows, as they
    were written (ids, attempts), the per-checkpoint, best and held-out figures of the report."""
    with sqlite3.connect(os.path.join(eval_dir, "votes.sqlite")) as db:
        votes = db.execute("SELECT v.id, t.id, t.checkpoint, t.case_idx, t.trial_idx, t.seed, v.attempt, v.evaluator,"
                           " v.vote FROM votes v JOIN trials t ON t.id = v.trial_id ORDER BY v.id").fetchall()
        rollouts = [(*row[:-1], {k: v for k, v in json.loads(row[-1]).items() if k not in WALL_TIME})
                    for row in db.execute("SELECT t.checkpoint, t.case_idx, t.trial_idx, r.attempt, r.success,"
                                          " r.summary FROM rollouts r JOIN trials t ON t.id = r.trial_id"
                                          " ORDER BY t.id, r.attempt")]
    summary = json.load(open(os.path.join(eval_dir, "summary.json")))
    best = {k: v for k, v in summary["best"].items() if k != "link"}  # <eval_dir>/best.ckpt
    return {"votes": votes, "rollouts": rollouts, "checkpoints": summary["checkpoints"], "best": best,
            "best_heldout": summary["best_heldout"]}


CURRENT_VOTES = """SELECT t.checkpoint, t.case_idx, t.trial_idx, r.success, v.evaluator, v.vote FROM trials t
             JOIN votes v ON v.trial_id = t.id AND v.attempt = t.attempt
             JOIN rollouts r ON r.trial_id = t.id AND r.attempt = t.attempt ORDER BY t.id, v.evaluator"""


def _counted(eval_dir):
    """The votes that count and the predicate's verdict, per trial, and the report's figures (attempts aside)."""
    with sqlite3.connect(os.path.join(eval_dir, "votes.sqlite")) as db:
        counted = db.execute(CURRENT_VOTES).fetchall()  # every trial is complete: the votes that count
    stored = _stored(eval_dir)
    return {"counted": counted, **{k: stored[k] for k in ("checkpoints", "best", "best_heldout")}}


def _episodes(eval_dir):
    """Each trial episode of rollouts.zarr: its trial and its actions."""
    with ReplayBuffer.open(os.path.join(eval_dir, "rollouts.zarr")) as rb:
        return [((m := rb.episode_meta(i))["operator"], m["case"], m["trial"], m["seed"],
                 rb.get_episode(i, keys=["action"])["action"]) for i in range(rb.n_episodes)]


def test_two_workers_store_and_report_what_the_serial_path_does(tiny_run, serial, tmp_path):
    eval_dir = str(tmp_path / "eval")
    evaluate(_config(tiny_run, eval_dir, workers=2))
    ours, theirs = _stored(eval_dir), _stored(serial)
    assert len(ours["votes"]) == 5 * 4 and ours["best_heldout"]["n"] == 1
    assert ours == theirs
    # rollouts.zarr: written by the main process alone, the episodes in the serial order.
    episodes, reference = _episodes(eval_dir), _episodes(serial)
    assert [e[:4] for e in episodes] == [e[:4] for e in reference] and len(episodes) == 5
    assert all(np.array_equal(a[4], b[4]) for a, b in zip(episodes, reference))
    # Each trial's videos, action log and trial.json, where the serial path puts them, naming its episode.
    for ckpt, case, index, attempt, _, summary in ours["rollouts"]:
        trial = os.path.join(eval_dir, "trials", ckpt, f"case_{case:02d}", f"trial_{index:02d}", f"attempt_{attempt}")
        written = json.load(open(os.path.join(trial, "trial.json")))
        assert {k: v for k, v in written.items() if k not in WALL_TIME} == summary
        assert sorted(os.listdir(trial)) == ["actions.npz", "camera_0.mp4", "camera_1.mp4", "trial.json"]
        assert episodes[summary["episode"]][2] == index


def test_an_interrupted_evaluation_with_workers_resumes_to_the_same_result(tiny_run, serial, tmp_path, monkeypatch):
    """The main process is interrupted between two votes of the third trial (two trials are under way then);
    re-running the command completes the evaluation with the results of an uninterrupted one."""
    eval_dir = str(tmp_path / "eval")
    cast = VoteStore.cast_vote
    calls = []

    def interrupted(self, *args, **kwargs):
        calls.append(args)
        if len(calls) == 2 * 4 + 2:
            raise KeyboardInterrupt("the evaluation is stopped")
        return cast(self, *args, **kwargs)

    monkeypatch.setattr(VoteStore, "cast_vote", interrupted)
    with pytest.raises(KeyboardInterrupt):
        evaluate(_config(tiny_run, eval_dir, workers=2))
    monkeypatch.setattr(VoteStore, "cast_vote", cast)
    with sqlite3.connect(os.path.join(eval_dir, "votes.sqlite")) as db:
        assert len(db.execute(CURRENT_VOTES).fetchall()) == 2 * 4 + 1   # two trials voted on, one vote on the third
    assert not os.path.exists(os.path.join(eval_dir, "summary.json"))
    evaluate(_config(tiny_run, eval_dir, workers=2))
    assert _counted(eval_dir) == _counted(serial)
    attempts = {(ckpt, index): attempt for ckpt, _, index, attempt, _, _ in _stored(eval_dir)["rollouts"]}
    assert attempts[("epoch=0002", 0)] == attempts[("epoch=0002", 1)] == 2  # the two under way ran again


@pytest.mark.parametrize("setting, message", [
    ({"ballot": "terminal"}, "workers=2: ballot=terminal has people vote on one trial at a time"),
    ({"env": "real"}, "workers=2: only the simulation \\(env=sim\\) runs trials in parallel"),
])
def test_workers_need_the_simulation_and_a_simulated_ballot(tiny_run, tmp_path, setting, message):
    with pytest.raises(ValueError, match=message):
        evaluate(_config(tiny_run, str(tmp_path / "eval"), **{"workers": 2, **setting}))
    assert not (tmp_path / "eval").exists()
