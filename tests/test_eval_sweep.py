"""Checkpoint sweeps: discovery, seeding, the report files, best.ckpt, Table I, and a tiny sim sweep."""
import csv
import json
import os
import sqlite3
import subprocess
import sys

import av
import numpy as np
import pytest
from helpers_eval import eval_overrides, shared_tiny_run
from helpers_train import IMAGE_SIZE
from hydra import compose, initialize_config_dir

from omegaconf import OmegaConf

from diffusion_framework.eval import report
from diffusion_framework.eval.ballot import SimBallot, TrialForVote
from diffusion_framework.eval.evaluate import eval_task, evaluate_heldout
from diffusion_framework.eval.report import EvalInfo, choose_best, write_report
from diffusion_framework.eval.sweep import (HELDOUT_SEED_OFFSET, CheckpointInfo, RolloutResult, find_checkpoints, plan,
                                             run_heldout, run_sweep, trial_seed)
from diffusion_framework.eval.votes import VoteStore
from diffusion_framework.eval.vpr import Rate, TrialOutcome, vpr_table

PANEL = ["ann", "bob", "cy", "dee"]


def _info(**changes) -> EvalInfo:
    """An eval's description as evaluate() gives it to the report, with `changes`."""
    return EvalInfo(**{"run_dir": "run", "task": "pick_place", "encoder": "resnet18", "denoiser": "transformer",
                       "architecture": "Res18/TF", "n_demos": 40, "evaluators": PANEL, "ballot": "sim",
                       "n_trials": 5, "policy": "EMA, ddim 10", **changes})
REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _touch(path, text="weights"):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)
    return str(path)


def _ckpts(tmp_path, epochs):
    return [CheckpointInfo(f"epoch={e:04d}", _touch(tmp_path / "run" / "checkpoints" / f"epoch={e:04d}.ckpt", str(e)), e)
            for e in epochs]


def test_find_checkpoints_orders_by_epoch_and_skips_aliases(tmp_path):
    run = tmp_path / "run"
    for name in ["epoch=0100.ckpt", "epoch=0050.ckpt", "latest.ckpt", "epoch=0150.ckpt"]:
        _touch(run / "checkpoints" / name)
    _touch(run / "eval" / "best.ckpt")
    os.symlink("epoch=0050.ckpt", run / "checkpoints" / "alias.ckpt")
    found = find_checkpoints(str(run))
    assert [(c.name, c.epoch) for c in found] == [("epoch=0050", 50), ("epoch=0100", 100), ("epoch=0150", 150)]
    picked = find_checkpoints(str(run), "checkpoints/epoch=01*.ckpt")
    assert [c.epoch for c in picked] == [100, 150]
    listed = find_checkpoints(str(run), [str(run / "checkpoints" / "latest.ckpt")])
    assert [c.name for c in listed] == ["latest"] and listed[0].epoch is None
    with pytest.raises(FileNotFoundError, match="matches no file"):
        find_checkpoints(str(run), "nope*.ckpt")
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        find_checkpoints(str(tmp_path / "missing"))


def test_trial_seeds_are_stable_and_distinct():
    seeds = {trial_seed(0, f"epoch={e}", c, t) for e in (50, 100) for c in range(10) for t in range(5)}
    assert len(seeds) == 100 and all(0 <= s < 2**31 for s in seeds)
    assert trial_seed(0, "epoch=50", 3, 1) == trial_seed(0, "epoch=50", 3, 1) != trial_seed(1, "epoch=50", 3, 1)
    keys = plan([CheckpointInfo("a", "a", 1)], [0, 1], 2)
    assert [(k.case, k.trial) for k in keys] == [(0, 0), (1, 0), (0, 1), (1, 1)]


def _outcomes(spec):
    """{ckpt: [(case, positives, n)]} -> complete trials with four votes each (no verdict: hardware).

    With (case, positives, successes, n): the predicate says success in the first `successes` trials.
    """
    out = []
    for ckpt, cases in spec.items():
        for case, k, *s, n in cases:
            for t in range(n):
                votes = {e: t < k or e != "dee" for e in PANEL}
                out.append(TrialOutcome(ckpt, case, t, votes, success=t < s[0] if s else None))
    return out


def test_best_checkpoint_tie_goes_to_the_later_epoch(tmp_path):
    ckpts = _ckpts(tmp_path, [50, 100, 150])
    table = vpr_table(_outcomes({"epoch=0050": [(0, 4, 5)], "epoch=0100": [(0, 2, 5)], "epoch=0150": [(0, 4, 5)]}))
    best = choose_best(table, ckpts)
    assert best["checkpoint"] == "epoch=0150" and best["tie_broken_by_later_epoch"]
    assert best["tied_with"] == ["epoch=0050"] and "later epoch" in best["note"]
    clear = choose_best(vpr_table(_outcomes({"epoch=0050": [(0, 5, 5)], "epoch=0150": [(0, 4, 5)]})), ckpts)
    assert clear["checkpoint"] == "epoch=0050" and not clear["tie_broken_by_later_epoch"]


def test_report_files(tmp_path):
    ckpts = _ckpts(tmp_path, [50, 100])
    table = vpr_table(_outcomes({"epoch=0050": [(0, 4, 5), (1, 0, 5)], "epoch=0100": [(0, 5, 5), (1, 3, 5)]}))
    eval_dir = str(tmp_path / "run" / "eval")
    info = _info()
    summary = write_report(eval_dir, table, ckpts, info)
    md = open(os.path.join(eval_dir, "report.md")).read()
    assert "| epoch=0050 | 50 | 4/5 = 0.80 [0.38, 0.96] | 0/5 = 0.00 [0.00, 0.43] | **4/10 = 0.40" in md
    assert "**Best checkpoint: epoch=0100**" in md and "With 5 trials per case a single case's interval is up to 0.6" in md
    rows = list(csv.DictReader(open(os.path.join(eval_dir, "vpr.csv"))))
    assert [(r["checkpoint"], r["case"], r["positives"], r["n"]) for r in rows] == [
        ("epoch=0050", "0", "4", "5"), ("epoch=0050", "1", "0", "5"), ("epoch=0050", "all", "4", "10"),
        ("epoch=0100", "0", "5", "5"), ("epoch=0100", "1", "3", "5"), ("epoch=0100", "all", "8", "10")]
    assert float(rows[0]["ci_low"]) == pytest.approx(0.3755, abs=5e-4)
    png = open(os.path.join(eval_dir, "vpr_vs_epoch.png"), "rb").read()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    best = os.path.join(eval_dir, "best.ckpt")
    assert os.path.realpath(best) == os.path.realpath(ckpts[1].path) and open(best).read() == "100"
    saved = json.load(open(os.path.join(eval_dir, "summary.json")))
    assert saved == json.loads(json.dumps(summary, default=str))
    assert saved["best"]["checkpoint"] == "epoch=0100" and saved["best"]["positives"] == 8
    assert saved["overall"]["n"] == 20 and saved["task"] == "pick_place"
    # Hardware (no predicate): no true success anywhere, the success columns are empty.
    assert "true success" not in md and "Held-out" not in md and "best_heldout" not in saved
    assert {(r["success"], r["success_ci_low"], r["success_ci_high"]) for r in rows} == {("", "", "")}
    assert saved["best"]["true_success"] is None and saved["overall_true_success"] is None
    assert all(c["true_success"] is None for c in saved["checkpoints"])
    # A later report (more checkpoints evaluated) moves best.ckpt atomically.
    table2 = vpr_table(_outcomes({"epoch=0050": [(0, 5, 5), (1, 5, 5)], "epoch=0100": [(0, 5, 5), (1, 3, 5)]}))
    write_report(eval_dir, table2, ckpts, info)
    assert open(best).read() == "50"


def test_report_gives_true_success_beside_the_vpr(tmp_path):
    ckpts = _ckpts(tmp_path, [50, 100])
    # (case, VPR positives, predicate successes, n): dee votes down trials the predicate passed.
    table = vpr_table(_outcomes({"epoch=0050": [(0, 4, 5, 5), (1, 0, 1, 5)],
                                 "epoch=0100": [(0, 5, 5, 5), (1, 3, 3, 5)]}))
    eval_dir = str(tmp_path / "eval")
    summary = write_report(eval_dir, table, ckpts, _info())
    md = open(os.path.join(eval_dir, "report.md")).read()
    assert "| case 0 | case 1 | all cases | true success (sim) |\n|---|---|---|---|---|---|" in md
    assert "| **4/10 = 0.40 [0.17, 0.69]** | 6/10 = 0.60 [0.31, 0.83] |" in md
    assert "All checkpoints together: 12/20 = 0.60 [0.39, 0.78]; true success (sim): 14/20 = 0.70" in md
    assert "n=10; true success (sim) 0.80 [0.49, 0.94]); epoch=0100 has the highest VPR" in md
    rows = list(csv.DictReader(open(os.path.join(eval_dir, "vpr.csv"))))
    assert [(r["case"], r["positives"], r["success"]) for r in rows[:3]] == [("0", "4", "1.0"), ("1", "0", "0.2"),
                                                                            ("all", "4", "0.6")]
    assert float(rows[1]["success_ci_low"]) == pytest.approx(0.0362, abs=5e-4)
    assert float(rows[1]["success_ci_high"]) == pytest.approx(0.6245, abs=5e-4)
    by_name = {c["checkpoint"]: c for c in summary["checkpoints"]}
    assert by_name["epoch=0050"]["vpr"] == 0.4 and by_name["epoch=0050"]["true_success"]["success"] == 0.6
    assert summary["best"]["checkpoint"] == "epoch=0100" and summary["best"]["true_success"]["positives"] == 8
    assert summary["overall_true_success"] == Rate(14, 20).as_dict("success")
    # The best is chosen by VPR even where the predicate would rank the checkpoints the other way.
    flipped = vpr_table(_outcomes({"epoch=0050": [(0, 3, 5, 5)], "epoch=0100": [(0, 4, 4, 5)]}))
    assert choose_best(flipped, ckpts)["checkpoint"] == "epoch=0100"


def test_table1_gathers_runs(tmp_path, capsys):
    root = tmp_path / "outputs"
    runs = [("pick_place", "Res18/UNet", 40, {"e": [(0, 4, 5), (1, 5, 5)]}),
            ("pick_place", "FPN/TF", 40, {"e": [(0, 5, 5), (1, 5, 5)]}),
            ("pick_place", "FPN/TF", 40, {"e": [(0, 1, 5), (1, 2, 5)]}),     # a weaker rerun
            ("block_pick", "Res18/TF", 30, {"e": [(0, 2, 5), (1, 3, 5)]})]
    for i, (task, arch, demos, spec) in enumerate(runs):
        ckpt = [CheckpointInfo("e", _touch(root / f"r{i}" / "e.ckpt"), 1)]
        write_report(str(root / f"r{i}" / "eval"), vpr_table(_outcomes(spec)), ckpt,
                     _info(run_dir=f"r{i}", task=task, architecture=arch, n_demos=demos))
    _touch(root / "other" / "summary.json", json.dumps({"something": "else"}))   # not ours: ignored
    assert report.main([str(root)]) == 0
    md = open(root / "table1.md").read()
    assert capsys.readouterr().out == md
    assert "| task | demo num | Res18/UNet | Res18/TF | FPN/TF |" in md
    assert "| pick_place | 40 | 0.90 [0.60, 0.98] (n=10) | - | 1.00 [0.72, 1.00] (n=10, best of 2 evaluations) |" in md
    assert "| block_pick | 30 | - | 0.50 [0.24, 0.76] (n=10) | - |" in md
    rows = list(csv.DictReader(open(root / "table1.csv")))
    assert {(r["task"], r["architecture"], r["vpr"], r["n_evaluations"]) for r in rows} == {
        ("block_pick", "Res18/TF", "0.5", "1"), ("pick_place", "Res18/UNet", "0.9", "1"),
        ("pick_place", "FPN/TF", "1.0", "2")}
    with pytest.raises(SystemExit):
        report.main([str(tmp_path / "empty_dir_that_is_missing")])


def test_sweep_protocol_with_an_injected_runner(tmp_path):
    """Sweep order, seeds, resume and votes with a trial runner that records what it was asked."""
    ckpts = _ckpts(tmp_path, [1, 2])
    calls = []

    def runner(spec):
        calls.append(spec)
        return RolloutResult(success=(spec.seed % 3 != 0), summary={"seed": spec.seed})

    eval_dir = str(tmp_path / "eval")
    ballot = SimBallot(PANEL, error_rate=0.2, error_rates={}, seed=3)
    with VoteStore(os.path.join(eval_dir, "votes.sqlite"), PANEL, {"seed": 5}) as store:
        table = run_sweep(ckpts[:1], [0, 1, 2], 2, store=store, ballot=ballot, run_trial=runner,
                          eval_dir=eval_dir, seed=5, progress=False)
        assert len(calls) == 6 and table.per_checkpoint["epoch=0001"].n == 6
        assert calls[0].record_dir.endswith(os.path.join("epoch=0001", "case_00", "trial_00", "attempt_1"))
        assert all(c.seed == trial_seed(5, c.key.checkpoint, c.key.case, c.key.trial) for c in calls)
        # Adding a checkpoint later runs only its trials.
        table = run_sweep(ckpts, [0, 1, 2], 2, store=store, ballot=ballot, run_trial=runner,
                          eval_dir=eval_dir, seed=5, progress=False)
        assert len(calls) == 12 and {c.key.checkpoint for c in calls[6:]} == {"epoch=0002"}
        expected = sorted((c.key.checkpoint, c.key.case, c.key.trial, e,
                           ballot.vote(e, TrialForVote(c.key, c.seed % 3 != 0))) for c in calls for e in PANEL)
        assert store.counted_votes() == expected
        assert table.overall == Rate(sum(o.positive for o in store.outcomes()), 12)
        verdicts = {(c.key.checkpoint, c.key.case, c.key.trial): c.seed % 3 != 0 for c in calls}
        assert {(o.checkpoint, o.case, o.trial): o.success for o in store.outcomes()} == verdicts
        assert table.success_overall == Rate(sum(verdicts.values()), 12) != table.overall   # the ballot erred


class _DeeErrsOnCase1Trial0:
    """A ballot that votes the predicate's verdict, except dee, who flips it on case 1 trial 0."""

    def vote(self, evaluator, trial):
        flipped = evaluator == "dee" and (trial.key.case, trial.key.trial) == (1, 0)
        return bool(trial.success) != flipped


def _heldout_runner(calls, crash_at=None):
    """epoch=0001 succeeds in trial 0 only, epoch=0002 always, held-out trials always; the
    `crash_at`-th held-out trial dies mid-rollout (the process is killed)."""
    def runner(spec):
        calls.append(spec)
        heldout = spec.key.checkpoint.endswith("@heldout")
        if heldout and crash_at is not None and sum(c.key.checkpoint.endswith("@heldout") for c in calls) == crash_at:
            raise KeyboardInterrupt("killed")
        return RolloutResult(success=heldout or spec.checkpoint.epoch == 2 or spec.key.trial == 0)
    return runner


def test_heldout_trials_reevaluate_the_chosen_checkpoint_on_new_seeds_and_resume(tmp_path):
    ckpts = _ckpts(tmp_path, [1, 2])
    eval_dir = str(tmp_path / "eval")
    db, protocol = os.path.join(eval_dir, "votes.sqlite"), {"seed": 5, "heldout_trials": 3}
    ballot, calls = _DeeErrsOnCase1Trial0(), []
    sweep = {"ballot": ballot, "eval_dir": eval_dir, "progress": False}
    with VoteStore(db, PANEL, protocol) as store:
        table = run_sweep(ckpts, [0, 1], 2, store=store, run_trial=_heldout_runner(calls), seed=5, **sweep)
        with pytest.raises(KeyboardInterrupt):   # killed during the second held-out trial
            evaluate_heldout(table, ckpts, [0, 1], 2, 3, seed=5, store=store,
                             run_trial=_heldout_runner(calls, crash_at=2), **sweep)
    sweep_calls, killed = calls[:8], calls[8:]
    assert [c.key.checkpoint for c in killed] == ["epoch=0002@heldout"] * 2
    calls.clear()
    with VoteStore(db, PANEL, protocol) as store:        # the same command again: resumes
        again = run_sweep(ckpts, [0, 1], 2, store=store, run_trial=_heldout_runner(calls), seed=5, **sweep)
        heldout = evaluate_heldout(again, ckpts, [0, 1], 2, 3, seed=5, store=store,
                                   run_trial=_heldout_runner(calls), **sweep)
        assert again == table and len(calls) == 5        # only the held-out trials not complete yet
        assert (calls[0].key, calls[0].attempt) == (killed[1].key, 2)
        assert calls[0].record_dir.endswith(os.path.join("epoch=0002@heldout", "case_01", "trial_00", "attempt_2"))
        heldout_calls = killed[:1] + calls
        assert {(c.checkpoint.path, c.checkpoint.epoch) for c in heldout_calls} == {(ckpts[1].path, 2)}
        assert sorted((c.key.case, c.key.trial) for c in heldout_calls) == [(k, t) for k in (0, 1) for t in range(3)]
        # Seeds no sweep trial used, derived from another sweep seed.
        assert not {c.seed for c in heldout_calls} & {c.seed for c in sweep_calls}
        assert all(c.seed == trial_seed(5 + HELDOUT_SEED_OFFSET, c.key.checkpoint, c.key.case, c.key.trial)
                   for c in heldout_calls)
        # A finished evaluation reruns nothing.
        calls.clear()
        assert evaluate_heldout(again, ckpts, [0, 1], 2, 3, seed=5, store=store,
                                run_trial=_heldout_runner(calls), **sweep) == heldout and calls == []
        with pytest.raises(ValueError, match="reuse the sweep's trial seeds"):
            run_heldout(ckpts[1], [0, 1], 3, sweep_seeds=[heldout_calls[0].seed], store=store,
                        run_trial=_heldout_runner(calls), seed=5, **sweep)
    assert evaluate_heldout(table, ckpts, [0, 1], 2, 0, seed=5, store=None, run_trial=None, **sweep) is None

    # The sweep: epoch=0001 VPR 1/4 (true 2/4), epoch=0002 3/4 (true 4/4); held-out 5/6 (true 6/6),
    # better than the chosen one's sweep figure, and still never a candidate for best.
    assert heldout.checkpoints == ["epoch=0002@heldout"] and table.checkpoints == ["epoch=0001", "epoch=0002"]
    assert (heldout.vpr("epoch=0002@heldout"), heldout.success("epoch=0002@heldout")) == (Rate(5, 6), Rate(6, 6))
    summary = write_report(eval_dir, table, ckpts, _info(n_trials=2), heldout=heldout)
    assert summary["best"]["checkpoint"] == "epoch=0002" and summary["best"]["positives"] == 3
    assert [c["checkpoint"] for c in summary["checkpoints"]] == ["epoch=0001", "epoch=0002"]
    h = summary["best_heldout"]
    assert (h["checkpoint"], h["chosen"], h["positives"], h["n"]) == ("epoch=0002@heldout", "epoch=0002", 5, 6)
    assert h["true_success"] == Rate(6, 6).as_dict("success")
    assert (h["sweep"]["positives"], h["sweep"]["n"], h["sweep"]["true_success"]["positives"]) == (3, 4, 4)
    assert [(c["case"], c["positives"], c["n"], c["true_success"]["positives"], c["sweep"]["positives"],
             c["sweep"]["true_success"]["positives"]) for c in h["per_case"]] == [(0, 3, 3, 3, 2, 2),
                                                                                  (1, 2, 3, 3, 1, 2)]
    assert json.load(open(os.path.join(eval_dir, "summary.json")))["best_heldout"] == h
    md = open(os.path.join(eval_dir, "report.md")).read()
    sweep_part, section = md.split("## Held-out re-evaluation of the chosen checkpoint")
    assert "@heldout" not in sweep_part and "**Best checkpoint: epoch=0002**" in sweep_part
    assert "biased upwards by the choice" in section and "6 new trials" in section
    assert ("| cases | VPR, sweep trials (chosen on) | true success (sim), sweep trials | VPR, held-out trials | "
            "true success (sim), held-out trials |") in section
    f = report._fmt
    assert f"| case 1 | {f(Rate(1, 2))} | {f(Rate(2, 2))} | {f(Rate(2, 3))} | {f(Rate(3, 3))} |" in section
    assert f"| all cases | {f(Rate(3, 4))} | {f(Rate(4, 4))} | {f(Rate(5, 6))} | {f(Rate(6, 6))} |" in section
    with pytest.raises(ValueError, match=r"expected exactly \['epoch=0001@heldout'\]"):
        write_report(eval_dir, vpr_table(_outcomes({"epoch=0001": [(0, 5, 5, 5)], "epoch=0002": [(0, 1, 1, 5)]})),
                     ckpts, _info(), heldout=heldout)


def test_case_seed_draws_other_layouts_and_is_refused_without_a_sim():
    task = OmegaConf.create({"name": "pick_place", "sim": {"task": "pick_place", "case_seed": 0}})
    moved, layouts = eval_task(task, 1)
    assert moved.sim.case_seed == 1 and task.sim.case_seed == 0 and moved.sim.task == "pick_place"
    assert layouts == {"case_seed": 1, "training_case_seed": 0}
    assert eval_task(task, None) == (task, None)
    with pytest.raises(ValueError, match="case_seed=1: task 'real_cups' has no sim config"):
        eval_task(OmegaConf.create({"name": "real_cups"}), 1)
    with pytest.raises(ValueError, match="case_seed must be null"):
        eval_task(task, "one")


# ---- a tiny sweep over two real checkpoints on the simulation -----------------------------------
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return shared_tiny_run(tmp_path_factory)


def _compose_eval(overrides):
    with initialize_config_dir(config_dir=os.path.join(REPO_ROOT, "conf"), version_base="1.3"):
        return compose(config_name="eval_real", overrides=overrides)


def test_eval_real_py_refuses_zero_trials_before_writing_votes(tiny_run, tmp_path):
    """n_trials=0 was refused only after votes.sqlite was written, which then refused the corrected re-run."""
    eval_dir = tmp_path / "eval"
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}  # what a user sees: no traceback
    result = subprocess.run([sys.executable, os.path.join(REPO_ROOT, "eval_real.py"), "env=sim",
                             *eval_overrides(tiny_run, str(eval_dir), n_trials=0)],
                            env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, result.stderr
    assert "n_trials=0: expected a whole number >= 1" in result.stderr and "Traceback" not in result.stderr
    assert not (eval_dir / "votes.sqlite").exists()


def test_task_evaluates_the_policy_on_another_tasks_scenes_where_cameras_and_actions_match(tiny_run, tmp_path,
                                                                                              monkeypatch):
    """eval_real.py task=<name>: the multi-task study measures the pretraining task again after a fine-tune. The
    scenes are that task's, the protocol and report say so, and an image size that is not the policy's is refused
    before anything is written."""
    from diffusion_framework.env import factory
    from diffusion_framework.eval.evaluate import evaluate
    from diffusion_framework.eval.votes import VoteStoreError

    eval_dir = str(tmp_path / "eval_basketball")
    with pytest.raises(ValueError, match=r"task=basketball: its task.image_size \[96, 96\] is not the policy's "
                                         rf"\[{IMAGE_SIZE}, {IMAGE_SIZE}\] \(trained on task pick_place\)"):
        evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, task="basketball")))
    assert not os.path.exists(eval_dir)

    built = []
    real_make_env = factory.make_env
    monkeypatch.setattr(factory, "make_env", lambda *a, **k: built.append(real_make_env(*a, **k)) or built[-1])
    other = {"task": "basketball", "task.image_size": f"[{IMAGE_SIZE},{IMAGE_SIZE}]", "cases": "[0]", "n_trials": 1}
    summary = evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, **other)))
    assert [env.task.name for env in built] == ["basketball"]
    assert summary["task"] == "pick_place" and summary["evaluated_task"] == "basketball"
    assert summary["overall"]["n"] == 2  # two checkpoints, one case, one trial
    assert "- evaluated on task basketball's scenes (the policy was trained on pick_place)" in \
        open(os.path.join(eval_dir, "report.md")).read()
    with pytest.raises(VoteStoreError, match=r"task: stored \"basketball\" vs now null"):  # not resumed as pick_place
        evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, cases="[0]", n_trials=1)))


def test_the_protocol_is_versioned_and_an_eval_dir_from_before_versions_resumes(tiny_run, tmp_path):
    """Protocol 2 stores every entry and its version; an eval dir begun before versions (version 1: an optional
    entry only where it was used, no version) resumes under its own rule without re-running a trial; a version
    this code does not know is refused."""
    from diffusion_framework.eval.evaluate import evaluate
    from diffusion_framework.eval.plan import PROTOCOL_VERSION, UNUSED_IN_V1
    from diffusion_framework.eval.votes import stored_protocol

    eval_dir = str(tmp_path / "eval")
    cfg = _compose_eval(eval_overrides(tiny_run, eval_dir, cases="[0]", n_trials=1))
    first = evaluate(cfg)
    db_path = os.path.join(eval_dir, "votes.sqlite")
    stored = stored_protocol(db_path)
    assert stored["version"] == PROTOCOL_VERSION == 2 and stored["heldout_trials"] == 0 and stored["task"] is None
    assert set(UNUSED_IN_V1) <= set(stored)

    with sqlite3.connect(db_path) as db:  # as a version-1 eval dir stored it
        unused = [k for k, v in UNUSED_IN_V1.items() if stored[k] == v]
        db.executemany("DELETE FROM meta WHERE key = ?", [("version",), *((k,) for k in unused)])
    trial_files = sorted(str(p) for p in (tmp_path / "eval" / "trials").rglob("trial.json"))
    resumed = evaluate(cfg)
    assert resumed["overall"] == first["overall"] and resumed["best"]["checkpoint"] == first["best"]["checkpoint"]
    assert sorted(str(p) for p in (tmp_path / "eval" / "trials").rglob("trial.json")) == trial_files  # none re-run
    assert "version" not in stored_protocol(db_path)

    with sqlite3.connect(db_path) as db:
        db.execute("INSERT INTO meta (key, value) VALUES ('version', '3')")
    with pytest.raises(ValueError, match="protocol version 3; this code knows versions 1 and 2"):
        evaluate(cfg)


def _same_layout(a, b):
    return a.keys() == b.keys() and all(np.allclose(a[k][0], b[k][0]) and a[k][1] == b[k][1] for k in a)


def test_tiny_sweep_on_sim_writes_report_tables_plot_and_best(tiny_run, tmp_path, monkeypatch):
    """... with one held-out trial per case for the chosen checkpoint, on layouts of case_seed 1."""
    from diffusion_framework.data.replay_buffer import ReplayBuffer
    from diffusion_framework.env import factory
    from diffusion_framework.eval.evaluate import evaluate
    from helpers_env import sim_world

    built = []

    def spy_make_env(*args, **kwargs):
        env = real_make_env(*args, **kwargs)
        built.append(env.scene.world.task)
        return env

    real_make_env = factory.make_env
    monkeypatch.setattr(factory, "make_env", spy_make_env)
    eval_dir = str(tmp_path / "eval")
    settings = {"rollout.latency_s": 0.05, "heldout_trials": 1, "case_seed": 1}
    cfg = _compose_eval(eval_overrides(tiny_run, eval_dir, **settings))
    summary = evaluate(cfg)
    names = ["epoch=0001", "epoch=0002"]
    assert [c["checkpoint"] for c in summary["checkpoints"]] == names
    assert all(c["n"] == 4 for c in summary["checkpoints"]) and summary["overall"]["n"] == 8
    assert summary["task"] == "pick_place" and summary["architecture"] == "Res18/UNet" and summary["n_demos"] == 4
    for name in ["report.md", "vpr.csv", "vpr_vs_epoch.png", "summary.json", "votes.sqlite"]:
        assert os.path.getsize(os.path.join(eval_dir, name)) > 0, name
    best = summary["best"]
    assert best["checkpoint"] in names
    assert os.path.realpath(os.path.join(eval_dir, "best.ckpt")) == os.path.realpath(best["path"])
    md = open(os.path.join(eval_dir, "report.md")).read()
    assert all(f"| {n} |" in md for n in names) and f"Best checkpoint: {best['checkpoint']}" in md
    rows = list(csv.DictReader(open(os.path.join(eval_dir, "vpr.csv"))))
    assert [(r["checkpoint"], r["case"]) for r in rows] == [(n, c) for n in names for c in ("0", "1", "all")]
    assert all(r["success"] != "" for r in rows) and summary["overall_true_success"]["n"] == 8

    # The chosen checkpoint again on one held-out trial per case, reported apart from the sweep.
    heldout = summary["best_heldout"]
    assert heldout["checkpoint"] == best["checkpoint"] + "@heldout" and heldout["n"] == 2
    assert heldout["sweep"]["n"] == 4 and [c["case"] for c in heldout["per_case"]] == [0, 1]
    assert heldout["true_success"]["n"] == 2 and "## Held-out re-evaluation of the chosen checkpoint" in md
    assert os.path.isdir(os.path.join(eval_dir, "trials", heldout["checkpoint"], "case_01", "trial_00", "attempt_1"))
    # The layouts are case_seed 1's, not training's case_seed 0's.
    assert summary["layouts"] == {"case_seed": 1, "training_case_seed": 0}
    assert "- layouts: case_seed 1 (training used 0)" in md
    [task] = built
    assert task.case_seed == 1
    assert _same_layout(task.case_layout(0), sim_world("pick_place", "task.sim.case_seed=1").task.case_layout(0))
    assert not _same_layout(task.case_layout(0), sim_world("pick_place").task.case_layout(0))

    # Every trial is recorded: videos at the control rate, the chunks with their due times, the counts.
    trial = os.path.join(eval_dir, "trials", "epoch=0001", "case_01", "trial_00", "attempt_1")
    info = json.load(open(os.path.join(trial, "trial.json")))
    actions = np.load(os.path.join(trial, "actions.npz"))
    assert info["policy_steps"] == len(actions["obs_time"]) > 0
    np.testing.assert_allclose(actions["action_time"] - actions["obs_time"][:, None],
                               np.broadcast_to(np.arange(1, 5) * 0.1 + 0.05, actions["action_time"].shape))
    assert actions["action"].shape == (info["policy_steps"], 4, 7) and np.isfinite(actions["action"]).all()
    counts = dict(zip(actions["count_keys"], actions["counts"].sum(axis=0)))  # what each hand-over dropped
    assert actions["queued"].sum() == info["executed"] and counts["dropped_stale"] == info["dropped_stale"]
    with av.open(os.path.join(trial, "camera_0.mp4")) as video:
        frames = [f.to_ndarray(format="rgb24") for f in video.decode(video=0)]
    assert len(frames) == info["executed"] and frames[0].shape == (IMAGE_SIZE, IMAGE_SIZE, 3)
    with ReplayBuffer.open(os.path.join(eval_dir, "rollouts.zarr")) as rb:
        assert rb.n_episodes == 10                          # 8 sweep trials + 2 held-out ones
        meta = rb.episode_meta(info["episode"])
        assert (meta["case"], meta["trial"], meta["operator"]) == (1, 0, "policy:epoch=0001")
        assert len(rb.get_episode(info["episode"], keys=["action"])["action"]) == info["executed"]

    # Running the same command again resumes: nothing is re-run, the results are the same. The protocol
    # records what `auto` chose, so naming the device it chose is the same protocol.
    with sqlite3.connect(os.path.join(eval_dir, "votes.sqlite")) as db:
        [(stored,)] = db.execute("SELECT value FROM meta WHERE key = 'policy'").fetchall()
    assert json.loads(stored)["device"] == "cpu" and json.loads(stored)["precision"] in ("fp32", "bf16")
    again = evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, **settings, **{"policy.device": "cpu"})))
    assert again["checkpoints"] == summary["checkpoints"] and again["best_heldout"] == summary["best_heldout"]
    with ReplayBuffer.open(os.path.join(eval_dir, "rollouts.zarr")) as rb:
        assert rb.n_episodes == 10
    # A different protocol in the same eval dir is refused instead of mixing results.
    with pytest.raises(ValueError, match="different protocol"):
        evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, **{"policy.num_inference_steps": 3})))


def test_evaluators_who_collected_the_training_data_are_refused_unless_allowed_and_recorded(tiny_run, tmp_path):
    from diffusion_framework.eval.evaluate import evaluate

    panel = {"evaluators": "[synth,bob,cy,dee]", "cases": "[0]", "n_trials": 1}  # synth teleoperated the data
    with pytest.raises(ValueError, match=r"evaluators \['synth'\] teleoperated the training demonstrations"):
        evaluate(_compose_eval(eval_overrides(tiny_run, str(tmp_path / "refused"), **panel)))
    assert not (tmp_path / "refused").exists()
    eval_dir = str(tmp_path / "allowed")
    summary = evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, allow_operator_evaluators="true", **panel)))
    assert summary["operator_evaluators"] == ["synth"]
    assert "evaluators who also collected the training data** (allow_operator_evaluators=true): synth" in \
        open(os.path.join(eval_dir, "report.md")).read()


def test_people_who_arranged_the_training_scenes_neither_judge_nor_arrange_the_trials_unless_recorded(tiny_run,
                                                                                                      tmp_path):
    """The paper's two operators per session (one teleoperates, one arranges the scenes) stay off the panel, and a
    person who did not collect the data sets each trial's initial conditions; who did is recorded per trial."""
    import csv

    from diffusion_framework.data.replay_buffer import ReplayBuffer
    from diffusion_framework.eval.evaluate import evaluate

    one = {"cases": "[0]", "n_trials": 1}
    with pytest.raises(ValueError, match=r"evaluators \['zoe'\] arranged the training scenes of .* arrangers \['zoe'\]"):
        evaluate(_compose_eval(eval_overrides(tiny_run, str(tmp_path / "judge"), evaluators="[zoe,bob,cy,dee]", **one)))
    with pytest.raises(ValueError, match=r"arranger \['synth'\] teleoperated the training demonstrations"):
        evaluate(_compose_eval(eval_overrides(tiny_run, str(tmp_path / "arrange"), arranger="synth", **one)))
    assert not (tmp_path / "judge").exists() and not (tmp_path / "arrange").exists()

    eval_dir = str(tmp_path / "allowed")
    summary = evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, arranger="zoe", allow_operator_evaluators="true",
                                                    **{"rollout.record_video": "true"}, **one)))
    assert summary["operator_arranger"] == "zoe" and summary["operator_evaluators"] == []
    assert "the trials' arranger also collected the training data** (allow_operator_evaluators=true): zoe" in \
        open(os.path.join(eval_dir, "report.md")).read()
    rows = list(csv.DictReader(open(os.path.join(eval_dir, "trials.csv"))))
    assert rows and {r["arranger"] for r in rows} == {"zoe"}
    with ReplayBuffer.open(os.path.join(eval_dir, "rollouts.zarr"), mode="r") as rb:
        assert {m["arranger"] for m in rb.episode_metas()} == {"zoe"}

    sim_dir = str(tmp_path / "sim")  # unset in the simulation: the simulation arranged them
    evaluate(_compose_eval(eval_overrides(tiny_run, sim_dir, **{"rollout.record_video": "false"}, **one)))
    assert {r["arranger"] for r in csv.DictReader(open(os.path.join(sim_dir, "trials.csv")))} == {"sim"}


def test_an_unset_arranger_on_hardware_is_recorded_as_unknown_with_a_warning(caplog):
    from diffusion_framework.eval.evaluate import trial_arranger

    assert trial_arranger("dee", simulated=False) == "dee" and trial_arranger(None, simulated=True) == "sim"
    with caplog.at_level("WARNING"):
        assert trial_arranger(None, simulated=False) == "unknown"
    assert "arranger is not set" in caplog.text


def test_stop_key_reads_the_terminal_without_blocking():
    import pty

    from diffusion_framework.eval.rollout import StopKey

    master, slave = pty.openpty()
    with os.fdopen(slave, "r") as terminal, StopKey("s", stream=terminal) as stop:
        assert stop() is False                     # nothing typed: returns at once
        os.write(master, b"x")
        assert stop() is False                     # another key does not stop the trial
        os.write(master, b"S")
        assert stop() is True
        assert stop() is False                     # the key press is consumed
    os.close(master)
    with open(os.devnull) as not_a_terminal, StopKey("s", stream=not_a_terminal) as stop:
        assert stop() is False


def test_latency_faithful_sim_charges_inference_and_reports_drops_per_trial(tiny_run, tmp_path):
    """rollout.inference_s charges the policy's thinking to the simulated clock: with a 0.1 s arm
    latency and 0.25 s per inference, each 4-action chunk (due 0.2..0.5 s after its observation,
    commanded 0.1..0.4 s after it) arrives when its first two command times have passed; with 0 s
    nothing is lost. With 0.1 s camera latency on top, observations are 0.1 s old when taken (but
    the first): three of four are lost, and the trial's episode and videos still save."""
    from diffusion_framework.data.replay_buffer import ReplayBuffer
    from diffusion_framework.eval.evaluate import evaluate

    counts = {}
    cameras = {"env.cameras.latency_s": "{camera_0:0.1,camera_1:0.1}", "rollout.record_video": "true"}
    for name, extra in (("none", {"rollout.inference_s": 0.0}), ("measured", {"rollout.inference_s": "measured"}),
                        ("charged", {"rollout.inference_s": 0.25}),
                        ("charged+cameras", {"rollout.inference_s": 0.25, **cameras})):
        eval_dir = str(tmp_path / f"eval_{name}")
        evaluate(_compose_eval(eval_overrides(tiny_run, eval_dir, **{
            "cases": "[0]", "n_trials": 1, "checkpoints": f"['{tiny_run}/checkpoints/epoch=0002.ckpt']",
            "env.latency.robot_action_s": 0.1, "rollout.record_video": "false", **extra})))
        [row] = list(csv.DictReader(open(os.path.join(eval_dir, "trials.csv"))))
        assert float(row["inference_ms_mean"]) > 0
        counts[name] = {k: int(row[k]) for k in ("dropped_stale", "executed", "policy_steps")}
        assert "## What the robot did, per trial" in open(os.path.join(eval_dir, "report.md")).read()
    assert counts["none"]["dropped_stale"] == 0 and counts["none"]["executed"] == 4 * counts["none"]["policy_steps"]
    charged = counts["charged"]
    assert charged["dropped_stale"] == charged["executed"] == 2 * charged["policy_steps"] > 0
    assert counts["measured"]["dropped_stale"] < charged["dropped_stale"]  # a tiny policy infers in << 0.25 s
    late = counts["charged+cameras"]
    assert late["dropped_stale"] == 3 * late["policy_steps"] - 1 and late["executed"] == late["policy_steps"] + 1
    with ReplayBuffer.open(os.path.join(tmp_path, "eval_charged+cameras", "rollouts.zarr")) as rb:
        assert rb.n_episodes == 1 and len(rb.get_episode(0, keys=["action"])["action"]) == late["executed"]
