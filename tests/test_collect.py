"""collect.py: scripted demonstrations into a real zarr buffer readable by the dataset; interrupts."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hydra.errors import ConfigCompositionException
from omegaconf.errors import MissingMandatoryValue

from diffusion_framework.data.dataset import EpisodeDataset
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env import make_env, make_teleop
from diffusion_framework.env.collection import collect, run_collect
from diffusion_framework.env.teleop.base import TeleopCommand, TeleopEvent
from diffusion_framework.sim.scene import SceneSpec
from helpers_env import compose_collect

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def overrides(tmp_path, *extra):
    return [f"dataset_path={tmp_path / 'demo.zarr'}", "operator=alice", "progress=false", *extra]


def test_rendered_collection_matches_the_task_shape_meta(tmp_path, capsys):
    cfg = compose_collect(overrides(tmp_path, "task=block_pick", "n_episodes=2", "start_case=4",
                                    "task.image_size=[48,64]"))
    summary = run_collect(cfg)
    assert summary.saved == 2 and summary.discarded_failed == 0
    assert "collection summary" in capsys.readouterr().out
    rb = ReplayBuffer.open(cfg.dataset_path)
    rb.validate()
    assert sorted(rb.keys()) == ["action", "camera_0", "camera_1", "robot_eef_pose", "robot_gripper_pwm", "timestamp"]
    ep = rb.get_episode(1)
    n = len(ep["timestamp"])
    assert ep["camera_0"].shape == (n, 48, 64, 3) and ep["camera_1"].dtype == np.uint8
    assert ep["robot_eef_pose"].shape == (n, 6) and ep["robot_eef_pose"].dtype == np.float32
    assert ep["robot_gripper_pwm"].shape == (n, 1) and ep["action"].shape == (n, 7)
    np.testing.assert_allclose(np.diff(ep["timestamp"]), 0.1, atol=1e-6)
    assert set(np.unique(ep["action"][:, 6])) == {1000.0, 2000.0}
    metas = [rb.episode_meta(i) for i in range(2)]
    assert [m["case"] for m in metas] == [4, 5]
    assert all(m["operator"] == "alice" and m["arranger"] == "sim" and m["task"] == "block_pick"
               and m["success"] is True and m["camera_setup"] == "default" and m["fps"] == 10.0 for m in metas)
    rb.close()
    ds = EpisodeDataset(cfg.dataset_path, cfg.task.shape_meta, horizon=16, n_obs_steps=2, n_action_steps=8)
    item = ds[0]
    assert item["obs"]["camera_0"].shape == (2, 3, 48, 64) and item["obs"]["state"].shape == (2, 7)
    assert item["action"].shape == (16, 7)


def test_failed_scripted_demos_are_discarded_and_counted(tmp_path):
    cfg = compose_collect(overrides(tmp_path, "env.render=false", "n_episodes=2", "task.time_limit_s=2",
                                    "max_attempts=3"))
    summary = run_collect(cfg)
    assert summary.saved == 0 and summary.discarded_failed == 3
    assert not os.path.exists(cfg.dataset_path) or ReplayBuffer.open(cfg.dataset_path).n_episodes == 0


class InterruptAfter:
    """Wraps a teleop and raises KeyboardInterrupt (Ctrl-C) on its n-th read."""

    def __init__(self, inner, n):
        self.inner, self.n, self.reads = inner, n, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def read(self, robot_state):
        self.reads += 1
        if self.reads == self.n:
            raise KeyboardInterrupt
        return self.inner.read(robot_state)


class DiscardFirstEpisode:
    """Wraps a teleop; the operator presses discard a few ticks into the first episode."""

    def __init__(self, inner):
        self.inner, self.episodes, self.reads = inner, 0, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def reset(self, seed=None):
        self.episodes += 1
        self.reads = 0
        self.inner.reset(seed)

    def read(self, robot_state):
        cmd = self.inner.read(robot_state)
        self.reads += 1
        if self.episodes == 1 and self.reads == 5:
            return TeleopCommand(cmd.target_pose, cmd.gripper_pwm, cmd.events | {TeleopEvent.DISCARD})
        return cmd


def test_operator_discard_retries_the_same_case(tmp_path):
    cfg = compose_collect(overrides(tmp_path, "task.image_size=[16,16]"))
    with make_env(cfg.env, cfg.task, replay_buffer_path=cfg.dataset_path) as env:
        summary = collect(env, DiscardFirstEpisode(make_teleop(cfg.teleop, env)), 2, "carol", progress=False)
    assert summary.discarded_by_operator == 1 and summary.saved == 2
    rb = ReplayBuffer.open(cfg.dataset_path)
    assert [rb.episode_meta(i)["case"] for i in range(rb.n_episodes)] == [0, 1]
    assert all(rb.episode_meta(i)["operator"] == "carol" for i in range(2))


def test_ctrl_c_loses_only_the_episode_in_flight(tmp_path):
    cfg = compose_collect(overrides(tmp_path, "task.image_size=[32,32]"))
    with make_env(cfg.env, cfg.task, replay_buffer_path=cfg.dataset_path) as env:
        teleop = InterruptAfter(make_teleop(cfg.teleop, env), n=150)  # episode 1 is ~100 ticks
        summary = collect(env, teleop, 5, "alice", progress=False)
        assert summary.interrupted and summary.saved == 1 and not env.recording
    rb = ReplayBuffer.open(cfg.dataset_path)
    rb.validate()
    assert rb.n_episodes == 1 and rb.episode_meta(0)["case"] == 0


def test_operator_is_required(tmp_path):
    cfg = compose_collect([f"dataset_path={tmp_path / 'x.zarr'}", "env.render=false"])
    with pytest.raises(MissingMandatoryValue, match="operator"):
        run_collect(cfg)


def test_cli_sigint_keeps_saved_episodes(tmp_path):
    path = tmp_path / "cli.zarr"
    proc = subprocess.Popen(
        [sys.executable, "collect.py", "env=sim", "task=pick_place", "teleop=scripted", "operator=bob",
         "n_episodes=200", f"dataset_path={path}", "task.image_size=[32,32]", f"hydra.run.dir={tmp_path}/run"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 90
        while time.time() < deadline:
            if path.exists() and ReplayBuffer.open(path).n_episodes >= 1:
                break
            time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert "interrupted" in out and "True" in out.split("interrupted")[1].splitlines()[0]
    rb = ReplayBuffer.open(path)
    rb.validate()
    assert 1 <= rb.n_episodes < 200


def test_a_signal_stops_collection_at_the_next_tick_not_where_it_lands():
    from diffusion_framework.env.collection import _InterruptBetweenTicks

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with _InterruptBetweenTicks() as interrupt:
        os.kill(os.getpid(), signal.SIGINT)  # lands here, e.g. inside a render or an episode write
        time.sleep(0.05)                     # ...which goes on undisturbed
        with pytest.raises(KeyboardInterrupt, match=f"signal {int(signal.SIGINT)}"):
            interrupt.check()                # the loop stops at its next tick
        with pytest.raises(KeyboardInterrupt, match="twice"):
            os.kill(os.getpid(), signal.SIGTERM)  # a second signal does not wait
            time.sleep(0.05)
    assert {s: signal.getsignal(s) for s in before} == before  # whatever they were (CI may ignore SIGINT)


def test_scripted_demos_can_end_once_the_task_is_done_instead_of_back_home(tmp_path):
    lengths, last_positions = {}, {}
    for home in ("true", "false"):
        cfg = compose_collect(overrides(tmp_path, "env.render=false", "n_episodes=1",
                                        f"teleop.return_home={home}", f"dataset_path={tmp_path / home}.zarr"))
        assert run_collect(cfg).saved == 1  # saved only on success: the task is done either way
        with ReplayBuffer.open(cfg.dataset_path) as rb:
            ep = rb.get_episode(0, keys=["robot_eef_pose"])
        lengths[home], last_positions[home] = len(ep["robot_eef_pose"]), ep["robot_eef_pose"][-1, :3]
    home = np.asarray(SceneSpec.home)
    assert lengths["false"] < lengths["true"]
    assert np.linalg.norm(last_positions["true"] - home) < 0.02 < np.linalg.norm(last_positions["false"] - home)


def test_a_negative_episode_count_is_refused_by_name(tmp_path):
    with pytest.raises(ConfigCompositionException, match=r"n_episodes=-2: expected a whole number >= 1"):
        compose_collect([f"dataset_path={tmp_path / 'x.zarr'}", "env.render=false", "operator=t", "n_episodes=-2"])


@pytest.mark.parametrize("override, message", [
    ("n_episodes=1.5", "Error merging override n_episodes=1.5"),  # was truncated to 1 episode
    ("max_attempts=0", "max_attempts=0: expected null or a whole number >= 1"),  # was an empty buffer
])
def test_collect_py_refuses_a_nonsense_count_before_writing_anything(tmp_path, override, message):
    path = tmp_path / "x.zarr"
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}  # what a user sees: no traceback
    result = subprocess.run([sys.executable, "collect.py", "operator=t", "env.render=false", "progress=false",
                             f"dataset_path={path}", f"hydra.run.dir={tmp_path}/run", override],
                            cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1 and message in result.stderr and "Traceback" not in result.stderr, result.stderr
    assert not path.exists()
