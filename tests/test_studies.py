"""The paper's experiments as studies (python -m diffusion_framework.studies study=<name>): every
stage command a study plans is a valid config of its script, a small study really runs collect ->
train -> evaluate and resumes without redoing anything, and a failed stage is reported, not hidden."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from diffusion_framework.configs import compose_config, compose_with_choices
from diffusion_framework.eval.report import table1, table1_markdown
from diffusion_framework.studies.runner import Runner, StageFailed, task_facts
from diffusion_framework.studies.scale import Scale
from diffusion_framework.studies.tables import vpr_cell
from helpers_train import REPO_ROOT

STUDIES = ["table1", "demo_scaling", "multitask_finetune", "camera_placement"]
PAPER_TABLE1 = {  # shared/paper/table1_tasks.csv: task -> VPR of res18_unet, res18_tf, res34_tf, fpn_tf
    "pick_place": (0.92, 0.92, 0.80, 0.82), "block_pick": (0.63, 0.74, 0.56, 0.70),
    "basketball": (0.92, 0.92, 0.80, 0.867), "ring_toss": (0.26, 0.60, 0.70, 0.72),
    "cup_stack": (0.26, 0.575, 0.70, 0.80), "shape_distinguish": (0.167, 0.33, 0.20, 0.42),
    "which_cube": (0.083, 0.33, 0.35, 0.35), "pick_small": (0.167, 0.20, 0.667, 0.60),
    "pick_big": (0.267, 0.50, 0.267, 0.766), "pick_big_v2": (0.45, 0.557, 0.50, 0.783)}


def study(name: str, *overrides: str):
    cfg, choices = compose_with_choices("study", [f"study={name}", *overrides])
    return OmegaConf.to_object(cfg.study), cfg


def planned(name: str, *overrides: str) -> list[list[str]]:
    """The stage commands of a dry run of the study."""
    plan, _ = study(name, *overrides)
    runner = Runner("/nonexistent/study", plan.scale, data_root="/nonexistent/data", dry_run=True)
    plan.run(runner)
    return runner.planned


def test_each_task_carries_the_papers_vpr_per_architecture():
    for task, vprs in PAPER_TABLE1.items():
        paper = task_facts(task).paper.vpr
        assert [paper.res18_unet, paper.res18_transformer, paper.res34_transformer, paper.fpn_transformer] == \
            pytest.approx(list(vprs)), task


@pytest.mark.parametrize("name", STUDIES + [f"{s}_small" for s in STUDIES])
def test_every_stage_a_study_plans_is_a_valid_command_of_its_script(name):
    commands = planned(name)
    assert {c[0] for c in commands} == {"collect.py", "train.py", "eval_real.py"}
    for script, *overrides in commands:
        compose_config(script.removesuffix(".py"), overrides)  # raises on a misspelt key or a bad value


def test_table1_trains_every_task_with_every_architecture_at_its_demo_count():
    trains = [c for c in planned("table1") if c[0] == "train.py"]
    assert len(trains) == 40
    cells = {(o.split("=")[1] for o in c if o.startswith(("task=", "+experiment/table1="))) for c in trains}
    assert len({tuple(c) for c in cells}) == 40
    pick_big = compose_config("train", [c for c in trains if "task=pick_big" in c][0][1:])
    assert pick_big.task.image_size == [96, 96] and pick_big.task.n_cases == 6  # the paper's size
    small = compose_config("train", [c for c in planned("table1_small") if c[0] == "train.py"][0][1:])
    assert small.task.image_size == [32, 32] and small.task.n_cases == 2 and small.training.max_steps == 50


def test_the_cpu_scale_trains_each_task_for_its_budget_on_the_papers_data_and_holds_out_trials():
    commands = planned("table1", "study/scale=cpu", "study.architectures=[res18_unet]")
    for script, *overrides in commands:
        compose_config(script.removesuffix(".py"), overrides)
    budgets = {}
    for script, *overrides in commands:
        if script == "train.py":
            cfg = compose_config("train", overrides)
            assert cfg.task.image_size == [32, 32] and cfg.task.n_cases == task_facts(cfg.task.name).n_cases
            budgets[cfg.task.name] = cfg.training.max_steps
        if script == "eval_real.py":
            assert compose_config("eval_real", overrides).heldout_trials == 3
    multi_step = {"block_pick", "ring_toss", "cup_stack", "which_cube"}
    assert budgets == {task: 12000 if task in multi_step else 6000 for task in PAPER_TABLE1}
    demos = {c[1].removeprefix("task="): int(next(o for o in c if o.startswith("n_episodes=")).split("=")[1])
             for c in commands if c[0] == "collect.py"}
    assert demos == {task: int(task_facts(task).paper.n_demos) for task in PAPER_TABLE1}


def collected(name: str, *overrides: str) -> list[tuple[str, int]]:
    """(task, demonstrations) each collect stage of the study's dry run asks for, in order."""
    return [(c[1].removeprefix("task="), int(next(o for o in c if o.startswith("n_episodes=")).split("=")[1]))
            for c in planned(name, *overrides) if c[0] == "collect.py"]


def trained(name: str, *overrides: str) -> list[str]:
    """The run dirs (relative to the study's runs/) each train stage of the study's dry run writes."""
    return [next(o for o in c if o.startswith("hydra.run.dir=")).split("/runs/")[1]
            for c in planned(name, *overrides) if c[0] == "train.py"]


def test_demo_scaling_keeps_the_papers_demo_ratios_and_trains_one_task_at_two_counts():
    assert collected("demo_scaling") == [("pick_small", 60), ("pick_big", 60), ("pick_big", 120), ("pick_big_v2", 240)]
    assert collected("demo_scaling_small") == [("pick_small", 6), ("pick_big", 6), ("pick_big", 12), ("pick_big_v2", 24)]
    assert trained("demo_scaling") == ["pick_small_60demos/fpn_transformer", "pick_big_60demos/fpn_transformer",
                                       "pick_big_120demos/fpn_transformer", "pick_big_v2_240demos/fpn_transformer"]
    with pytest.raises(Exception, match=r"study.other_counts: \['cup_stack'\] not in study.tasks"):
        study("demo_scaling", "+study.other_counts.cup_stack=[10]")


def test_demo_scaling_and_multitask_at_the_cpu_scale_reuse_table1s_cells():
    """With the scale's budgets, demo scaling trains nothing Table I trains but PickBig at 60, and the multi-task
    study only the fine-tune: its pretrained policy and its from-scratch one are Table I's."""
    table1 = set(trained("table1", "study/scale=cpu", "study.architectures=[res18_unet]"))
    scaling = trained("demo_scaling", "study/scale=cpu", "study.architecture=res18_unet")
    assert [run for run in scaling if run not in table1] == ["pick_big_60demos/res18_unet"]
    multitask = trained("multitask_finetune", "study/scale=cpu", "study.architecture=res18_unet",
                        "study.pretrain=[]", "study.finetune=[]")
    assert [run for run in multitask if run not in table1] == ["basketball+block_pick_330demos/res18_unet_finetuned"]


def test_multitask_fine_tunes_from_the_pretrained_checkpoint_on_both_buffers():
    commands = planned("multitask_finetune")
    trains = [compose_config("train", c[1:]) for c in commands if c[0] == "train.py"]
    pretrain, tuned, scratch = trains
    assert pretrain.task.name == "basketball" and pretrain.training.num_epochs == 650
    assert tuned.training.init_from.startswith("/nonexistent/study/runs/basketball_100demos/")
    assert [os.path.basename(p) for p in tuned.training.dataset_paths] == \
        ["basketball_100demos.zarr", "block_pick_330demos.zarr"]
    assert tuned.task.name == scratch.task.name == "block_pick" and scratch.training.init_from is None
    assert tuned.training.num_epochs == scratch.training.num_epochs == 50  # the same budget
    # The fine-tuned policy is measured on both tasks: does it keep Basketball?
    evals = [compose_config("eval_real", c[1:]) for c in commands if c[0] == "eval_real.py"]
    on = {(os.path.relpath(e.eval_dir, "/nonexistent/study/runs"), e.task.name if e.get("task") else None) for e in evals}
    assert on == {("basketball_100demos/fpn_transformer_training.num_epochs-650/eval", None),
                  ("basketball+block_pick_330demos/fpn_transformer_finetuned/eval", None),
                  ("basketball+block_pick_330demos/fpn_transformer_finetuned/eval_basketball", "basketball"),
                  ("block_pick_330demos/fpn_transformer_training.num_epochs-50/eval", None)}


def test_camera_placement_collects_each_placement_and_evaluates_at_unseen_ones():
    commands = planned("camera_placement")
    collects = [compose_config("collect", c[1:]) for c in commands if c[0] == "collect.py"]
    assert {(c.env.cameras.setup, c.n_episodes) for c in collects} == {("default", 330), ("default", 40),
                                                                     ("side", 40)}
    evals = [compose_config("eval_real", c[1:]) for c in commands if c[0] == "eval_real.py"]
    assert sorted(e.env.cameras.setup for e in evals) == sorted(["default", "side", "left", "low"] * 2)


def test_scale_refuses_impossible_sizes():
    with pytest.raises(ValueError, match="demo_fraction=0"):
        Scale(name="x", demo_fraction=0)
    with pytest.raises(ValueError, match="max_cases=0"):
        Scale(name="x", max_cases=0)
    with pytest.raises(ValueError, match="the tasks are .*pick_place"):
        task_facts("pick_plase")
    plan, _ = study("table1_small", "study.architectures=[res18_unett]")
    with pytest.raises(ValueError, match="res18_unett"):
        plan.run(Runner("/nonexistent", plan.scale, dry_run=True))


def test_a_failed_stage_is_recorded_and_the_study_goes_on(tmp_path):
    runner = Runner(str(tmp_path), Scale(name="t"))
    assert runner.cell(runner._stage, "train", "bad", ["-c", "print('boom'); raise SystemExit(3)"]) is None
    assert len(runner.failures) == 1 and "exit 3" in runner.failures[0] and "boom" in runner.failures[0]
    assert not (tmp_path / "done").exists()  # not marked done: a re-run tries it again
    runner._stage("train", "good", ["-c", "print('fine')"])
    with pytest.raises(StageFailed):
        runner._stage("train", "bad", ["-c", "raise SystemExit(1)"])
    runner._stage("train", "good", ["-c", "raise SystemExit(1)"])  # done before: not run again
    records = [json.loads(line) for line in (tmp_path / "stages.jsonl").read_text().splitlines()]
    assert [(r["name"], r["rc"]) for r in records] == [("bad", 3), ("good", 0), ("bad", 1)]


def test_cells_and_the_operator_split_of_table1():
    summary = {"kind": "vpr_eval_summary", "task": "pick_place", "n_demos": 10, "architecture": "Res18/UNet",
               "best": {"vpr": 0.5, "ci_low": 0.2, "ci_high": 0.8, "positives": 2, "n": 4, "checkpoint": "e",
                        "true_success": {"success": 0.75, "positives": 3, "n": 4}}}
    assert vpr_cell(summary) == "0.50 (2/4), true 3/4" and vpr_cell(None) == "-"
    heldout = {**summary, "best_heldout": {"true_success": {"success": 0.6, "positives": 3, "n": 5}}}
    assert vpr_cell(heldout) == "0.50 (2/4), true 3/4; held-out true 0.60 (3/5)"  # a summary without intervals
    heldout["best_heldout"] = {"vpr": 0.4, "positives": 2, "n": 5, "true_success": {
        "success": 0.6, "positives": 3, "n": 5, "ci_low": 0.231, "ci_high": 0.882}}
    assert vpr_cell(heldout) == "0.50 (2/4), true 3/4; held-out true 0.60 (3/5) [0.23, 0.88], VPR 0.40 (2/5)"
    runs = [{**summary, "operators": ["alice"]}, {**summary, "operators": ["bob"],
                                                   "best": {**summary["best"], "vpr": 0.25}}]
    assert len(table1(runs)) == 1  # one cell: the best of the two
    split = table1_markdown(table1(runs, by_operator=True))
    assert "| operators |" in split and "| pick_place | 10 | alice | 0.50" in split and "| bob | 0.25" in split


def run_study(tmp_path, *overrides: str) -> str:
    argv = [sys.executable, "-m", "diffusion_framework.studies", f"root={tmp_path / 'out'}",
            f"data_root={tmp_path / 'data'}", "study.scale.max_cases=1", "study.scale.demo_fraction=0.01",
            "study.scale.train=['experiment=cpu_small','training.max_steps=2','training.checkpoint_every=1000',"
            "'training.val_every=100']",
            "study.scale.evaluate=['n_trials=1','rollout.time_limit_s=2','progress=false']", *overrides]
    proc = subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=900,
                          env={**os.environ, "MUJOCO_GL": "osmesa", "WANDB_MODE": "disabled"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


def test_a_small_table1_runs_every_stage_for_real_and_a_rerun_redoes_nothing(tmp_path):
    small = ["study=table1_small", "study.tasks=[pick_place]", "study.architectures=[res18_unet]"]
    out = run_study(tmp_path, *small)
    assert [line.split()[1] for line in out.splitlines() if line.startswith("== ")] == \
        ["collect", "train", "evaluate"]
    run = tmp_path / "out" / "runs" / "pick_place_3demos" / "res18_unet"
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert summary["n_demos"] == 3 and summary["operators"] == ["scripted_expert"] and summary["best"]["n"] == 1
    table = (tmp_path / "out" / "table1_small.md").read_text()
    assert f"| pick_place | 3 (280) | {vpr_cell(summary)} | 0.92 |" in table
    again = run_study(tmp_path, *small)
    assert all(line.endswith("done before") for line in again.splitlines() if line.startswith("== "))
    assert (tmp_path / "out" / "table1_small.md").read_text().split("\nThis invocation")[0] == \
        table.split("\nThis invocation")[0]


@pytest.mark.slow
def test_a_small_camera_placement_fine_tunes_on_two_placements_and_evaluates_at_unseen_ones(tmp_path):
    # evaluated at the unseen placement only: at the trained one it is a run's plain evaluation (the test above)
    run_study(tmp_path, "study=camera_placement_small", "study.architecture=res18_unet",
              "study.eval_cameras=[sim_low]", "study.finetune=['training.max_steps=2']")
    from diffusion_framework.data.replay_buffer import ReplayBuffer

    side = ReplayBuffer.open(str(tmp_path / "data" / "study_cpu_small" / "block_pick_sim_side_1demos.zarr"))
    assert side.n_episodes == 1 and side.episode_meta(0)["camera_setup"] == "side"
    runs = tmp_path / "out" / "runs"
    tuned = runs / "block_pick_sim+sim_side_1demos" / "res18_unet_finetuned"
    manifest = json.loads((tuned / "manifest.json").read_text())
    assert len(manifest["splits"]) == 2 and manifest["n_demos"] == 2
    for run in (runs / "block_pick_4demos" / "res18_unet", tuned):
        low = json.loads((run / "eval_camera_sim_low" / "summary.json").read_text())
        assert low["best"]["n"] == 1
    table = (tmp_path / "out" / "camera_placement_small.md").read_text()
    assert "| fine-tuned on sim+sim_side |" in table and "sim_low (unseen)" in table
