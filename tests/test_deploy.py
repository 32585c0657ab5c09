"""deploy.py: one chosen policy on the sim, episode after episode, recorded as policy rollouts; its keys,
its policy resolution, its safety stops and its refusals."""
import json
import os
import pty
import shutil
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest
import torch
from helpers_eval import shared_tiny_run
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from test_configs import _leaves, _schema_defaults

from diffusion_framework.configs import CONF_DIR, SCHEMAS, compose_config
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.safety import UnsafeActionError
from diffusion_framework.eval import deploy as deploy_mod
from diffusion_framework.eval.deploy import DeployConfig, deploy, file_sha256, resolve_policy

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEPS_PER_EPISODE = 3  # 1.2 s at 10 Hz, 4 actions (0.4 s) per chunk


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return shared_tiny_run(tmp_path_factory)


def _cfg(out_dir, **values):
    """deploy.yaml on the sim: short episodes, 2 DDIM steps, the cpu, into `out_dir`."""
    values = {"out_dir": str(out_dir), "rollout.time_limit_s": 1.2, "policy.num_inference_steps": 2,
              "policy.device": "cpu", **values}
    return compose_config("deploy", [f"{k}={v}" for k, v in values.items()])


def _rows(out_dir):
    with open(os.path.join(out_dir, "deploy.jsonl")) as f:
        return [json.loads(line) for line in f]


class _Boundary:
    """The real policy, with `hook(call)` run before each of its predictions (0, 1, ...); `nan`: its
    actions replaced by NaN. The only fake of these tests."""

    def __init__(self, policy, hook=None, nan=False):
        self.policy, self.hook, self.nan, self.calls = policy, hook, nan, 0

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def predict_action(self, obs, generator=None):
        if self.hook is not None:
            self.hook(self.calls)
        self.calls += 1
        out = self.policy.predict_action(obs, generator=generator)
        return {**out, "action": torch.full_like(out["action"], float("nan"))} if self.nan else out


def _at_the_boundary(monkeypatch, **kwargs):
    real = deploy_mod.load_for_eval
    made = []

    def load(path, pcfg):
        policy, cfg = real(path, pcfg)
        made.append(_Boundary(policy, **kwargs))
        return made[-1], cfg
    monkeypatch.setattr(deploy_mod, "load_for_eval", load)
    return made




def test_two_recorded_sim_episodes_are_policy_rollouts_that_train_py_and_the_data_tools_read(tiny_run, tmp_path):
    from diffusion_framework.data.__main__ import main as data_main
    from diffusion_framework.data.dataset import EpisodeDataset
    from diffusion_framework.policy.loading import read_policy_config

    out = tmp_path / "deploy"
    summary = deploy(_cfg(out, run_dir=tiny_run, n_episodes=2, record="true", seed=3))
    latest = os.path.realpath(os.path.join(tiny_run, "checkpoints", "latest.ckpt"))  # the run has no eval/best.ckpt
    s = summary.as_dict()
    assert s["episodes"] == s["recorded"] == 2 and s["judged_by_predicate"] == 2 and s["error"] is None
    assert s["mean_duration_s"] == pytest.approx(1.2)
    rows = _rows(out)
    assert [(r["episode"], r["case"], r["buffer_episode"]) for r in rows] == [(0, 0, 0), (1, 1, 1)]
    assert all(r["checkpoint"] == latest and r["outcome_source"] == "predicate" for r in rows)
    assert json.load(open(out / "summary.json"))["episodes"] == 2

    path = str(out / "rollouts.zarr")
    with ReplayBuffer.open(path) as rb:
        rb.validate()
        assert rb.n_episodes == 2
        for i, row in enumerate(rows):
            meta, data = rb.episode_meta(i), rb.get_episode(i)
            assert meta["source"] == "policy" and meta["operator"] == "policy:latest" and meta["deploy_episode"] == i
            assert meta["checkpoint_path"] == latest and meta["checkpoint_sha256"] == file_sha256(latest)
            assert meta["weights_sha256"] == file_sha256(latest.replace(".ckpt", ".safetensors"))  # the EMA weights
            assert meta["outcome"] == ("success" if meta["success"] else "failure") == row["outcome"]
            assert (meta["outcome_source"], meta["marked_by"], meta["success_known"]) == ("predicate",) * 2 + (True,)
            assert meta["predicate_success"] == meta["success"] and meta["end"] == row["end"]
            n = len(data["action"])
            assert n == row["executed"] == meta["action_counts"]["executed"] > 0
            assert data["policy_chunk"].shape == (n, 4, 7) and data["camera_0"].shape == (n, 16, 16, 3)
            steps = data["policy_step"]
            assert list(np.unique(steps)) == list(range(row["policy_steps"])) and np.all(np.diff(steps) >= 0)
            for step in np.unique(steps):  # every tick of one inference carries that inference's chunk
                chunks = data["policy_chunk"][steps == step]
                assert np.all(chunks == chunks[0])
            assert not np.allclose(data["policy_chunk"][steps == 0][0], data["policy_chunk"][steps == 1][0])

    shape_meta = OmegaConf.to_container(read_policy_config(latest.replace(".ckpt", ".safetensors")).task.shape_meta)
    windows = EpisodeDataset(path, shape_meta, horizon=8, n_obs_steps=2, n_action_steps=4,
                             filters={"source": "policy"})
    assert len(windows) > 0 and windows[0]["action"].shape == (8, 7)
    assert data_main(["inspect", path, "--validate"]) == 0

    # Another session appending to the same buffer goes on counting (new seeds, not copies).
    deploy(_cfg(tmp_path / "again", run_dir=tiny_run, n_episodes=1, record="true", seed=3, dataset_path=path))
    [row] = _rows(tmp_path / "again")
    with ReplayBuffer.open(path) as rb:
        assert rb.n_episodes == 3 and rb.episode_meta(2)["deploy_episode"] == 2 == row["episode"]
        assert row["case"] == 2 and rb.episode_meta(2)["seed"] not in (rb.episode_meta(0)["seed"],
                                                                        rb.episode_meta(1)["seed"])


def _touch(path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    open(path, "w").close()
    return str(path)


def test_run_dir_deploys_its_best_checkpoint_else_its_latest(tiny_run, tmp_path):
    from diffusion_framework.eval.report import link_best

    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(FileNotFoundError, match="has neither eval/best.ckpt nor checkpoints/latest.ckpt"):
        resolve_policy(None, str(run))
    latest = _touch(run / "checkpoints" / "latest.ckpt")
    assert resolve_policy(None, str(run)) == (latest, "run_dir's checkpoints/latest.ckpt: the run has no "
                                                      "eval/best.ckpt (eval_real.py chooses one)")
    best = _touch(run / "eval" / "best.ckpt")
    assert resolve_policy(None, str(run))[0] == best
    with pytest.raises(FileNotFoundError, match="policy_path='nope.ckpt' is not a file"):
        resolve_policy("nope.ckpt", None)
    with pytest.raises(FileNotFoundError, match="is not a folder"):
        resolve_policy(None, str(tmp_path / "missing"))

    # A copy of the tiny run whose evaluation chose epoch 1: deploying the run drives epoch 1.
    copy = tmp_path / "copy"
    shutil.copytree(os.path.join(tiny_run, "checkpoints"), copy / "checkpoints")
    (copy / "eval").mkdir()
    link_best(str(copy / "checkpoints" / "epoch=0001.ckpt"), str(copy / "eval"))
    deploy(_cfg(tmp_path / "best", run_dir=copy, n_episodes=1))
    [row] = _rows(tmp_path / "best")
    assert row["checkpoint"] == os.path.realpath(copy / "checkpoints" / "epoch=0001.ckpt")
    assert row["buffer_episode"] is None
    # A policy file (.safetensors) deploys on its own; the raw weights need the .ckpt.
    policy_file = str(copy / "checkpoints" / "epoch=0002.safetensors")
    deploy(_cfg(tmp_path / "file", policy_path=f"'{policy_file}'", n_episodes=1))  # quoted: its name has a =
    assert _rows(tmp_path / "file")[0]["checkpoint"] == os.path.realpath(policy_file)
    with pytest.raises(ValueError, match="policy.use_ema=false: .* holds the eval \\(EMA\\) weights only"):
        deploy(_cfg(tmp_path / "raw", policy_path=f"'{policy_file}'", n_episodes=1, **{"policy.use_ema": "false"}))


def test_a_non_finite_action_from_the_policy_stops_the_arm_and_is_reported(tiny_run, tmp_path, monkeypatch, stops):
    _at_the_boundary(monkeypatch, nan=True)
    out = tmp_path / "deploy"
    cfg = _cfg(out, run_dir=tiny_run, n_episodes=2, record="true", **{"env.safety.max_nonfinite_per_episode": 0})
    with pytest.raises(UnsafeActionError, match="non-finite actions this episode"):
        deploy(cfg)
    assert stops  # the arm was told to stop
    [row] = _rows(out)
    assert row["end"] == "error" and "UnsafeActionError" in row["error"] and row["rejected_nonfinite"] == 4
    summary = json.load(open(out / "summary.json"))
    assert summary["episodes"] == 0 and "non-finite" in summary["error"]
    with ReplayBuffer.open(out / "rollouts.zarr", mode="a") as rb:  # nothing recorded, the lock released
        assert rb.n_episodes == 0


@pytest.mark.parametrize("how", ["ctrl-c", "exception"])
def test_a_stop_mid_episode_keeps_the_earlier_episodes_in_the_buffer(tiny_run, tmp_path, monkeypatch, stops, how):
    def hook(call):  # in the third episode, at its second inference
        if call == 2 * STEPS_PER_EPISODE + 1:
            if how == "ctrl-c":
                os.kill(os.getpid(), signal.SIGINT)
            else:
                raise RuntimeError("the policy's GPU fell off")
    _at_the_boundary(monkeypatch, hook=hook)
    out = tmp_path / "deploy"
    cfg = _cfg(out, run_dir=tiny_run, n_episodes=4, record="true")
    if how == "ctrl-c":
        summary = deploy(cfg)
        assert summary.interrupted and summary.as_dict()["episodes"] == 2
    else:
        with pytest.raises(RuntimeError, match="fell off"):
            deploy(cfg)
    assert stops
    rows = _rows(out)
    assert [r["end"] for r in rows[:2]] == ["time_limit"] * 2 and [r["buffer_episode"] for r in rows[:2]] == [0, 1]
    assert rows[2]["episode"] == 2 and rows[2]["end"] == ("interrupted" if how == "ctrl-c" else "error")
    with ReplayBuffer.open(out / "rollouts.zarr", mode="a") as rb:
        rb.validate()
        assert rb.n_episodes == 2 and [m["deploy_episode"] for m in rb.episode_metas()] == [0, 1]
        assert len(rb.get_episode(1)["action"]) == rows[1]["executed"]


def test_the_supervisors_keys_mark_pause_and_quit(tiny_run, tmp_path, monkeypatch):
    """At a terminal: b ends episode 0 marked bad; p pauses episode 1 until g ends it marked good (over the
    predicate's failure); q ends episode 2 and the session, which was to run 5."""
    master, slave = pty.openpty()

    def press(call):  # during each episode's second inference (each ends after it: calls 0-1, 2-3, 4-5)
        if call == 1:
            os.write(master, b"b")
        elif call == 3:
            os.write(master, b"p")
            threading.Timer(0.3, os.write, (master, b"g")).start()
        elif call == 5:
            os.write(master, b"q")
    _at_the_boundary(monkeypatch, hook=press)
    out = tmp_path / "deploy"
    with os.fdopen(slave, "r") as terminal:
        summary = deploy(_cfg(out, run_dir=tiny_run, n_episodes=5, record="true", supervisor="ann"), stream=terminal)
    os.close(master)
    rows = _rows(out)
    assert summary.quit and [r["end"] for r in rows] == ["stop_key"] * 3
    assert [(r["outcome"], r["outcome_source"], r["marked_by"]) for r in rows] == [
        ("failure", "person", "ann"), ("success", "person", "ann"), ("failure", "predicate", "predicate")]
    assert rows[1]["predicate_success"] is False and [r["quit"] for r in rows] == [False, False, True]
    with ReplayBuffer.open(out / "rollouts.zarr") as rb:
        assert [(m["outcome"], m["marked_by"], m["success"]) for m in rb.episode_metas()] == [
            ("failure", "ann", False), ("success", "ann", True), ("failure", "predicate", False)]


@pytest.mark.parametrize("override, message", [
    ("n_episodes=0", "n_episodes=0: expected null or a whole number >= 1"),
    ("seed=-1", "seed=-1: expected a whole number >= 0"),
    ("cases=[]", "cases=[]: expected null (every case) or a non-empty list"),
    ("record=true dataset_path=null", "dataset_path=null: expected a replay buffer path when record=true"),
    ("policy_path=x.ckpt", "policy_path='x.ckpt' and run_dir='run': expected one of them"),
    ("run_dir=null", "policy_path=null and run_dir=null: expected one of them"),
    ("n_episodes=two", "n_episodes=two"),
])
def test_bad_settings_are_refused_naming_the_key(override, message):
    with pytest.raises(ConfigCompositionException, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        deploy(compose_config("deploy", ["run_dir=run", *override.split()]))


def test_cases_the_task_lacks_are_refused(tiny_run, tmp_path):
    with pytest.raises(ValueError, match=r"cases=\[0, 12\]: \[12\] not in 0..9 \(task pick_place\)"):
        deploy(_cfg(tmp_path, run_dir=tiny_run, cases="[0,12]"))


def test_deploy_py_refuses_a_bad_value_in_one_line_before_loading_anything(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}  # what a user sees: no traceback
    result = subprocess.run([sys.executable, os.path.join(REPO_ROOT, "deploy.py"), f"run_dir={tmp_path}",
                             "n_episodes=0", f"out_dir={tmp_path / 'out'}"], env=env, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 1 and "n_episodes=0: expected null or a whole number >= 1" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "out" / "deploy.jsonl").exists()


def test_deploy_yaml_takes_its_settings_from_schemas_and_restates_no_default():
    raw = OmegaConf.to_container(OmegaConf.load(f"{CONF_DIR}/deploy.yaml"))
    defaults = raw.pop("defaults")
    assert "/schema/main/deploy@_here_" in defaults and SCHEMAS["main"]["deploy"] is DeployConfig
    assert "/schema/eval/policy@policy" in defaults and "/schema/eval/rollout@rollout" in defaults
    schema = _schema_defaults(DeployConfig)
    restated = {k: v for k, v in _leaves(raw).items() if k in schema and OmegaConf.create({"v": v}).v == schema[k]}
    assert restated == {}
    cfg = compose_config("deploy", ["run_dir=x"])
    assert OmegaConf.get_type(cfg) is DeployConfig and cfg.n_episodes is None and cfg.record is False
    assert cfg.dataset_path == os.path.join(cfg.out_dir, "rollouts.zarr") and cfg.policy.use_ema is True
