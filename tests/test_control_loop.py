"""The real-time control loop: scheduling under latency (simulated and wall time), chunks handed over
without blocking, the simulated arm's command latency, homing, the latency-faithful rollout."""
import time
from dataclasses import fields

import numpy as np
import pytest

from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env import make_env
from diffusion_framework.env.action_queue import ActionCounts
from diffusion_framework.env.collection import CollectionSummary, run_episode
from diffusion_framework.env.episode_recording import EpisodeStats
from diffusion_framework.env.homing import HomeConfig, homing_path
from diffusion_framework.env.teleop.base import Teleop, TeleopCommand, TeleopEvent
from diffusion_framework.eval.rollout import action_timestamps
from diffusion_framework.env.config import LatencyConfig
from helpers_env import FakeArm, compose_collect, make_fake_env, ramp, run_chunk

LATENCIES = [0.0, 0.05, 0.1, 0.15]


class StreamTeleop(Teleop):
    """Starts recording at its first read, moves the target +1 mm in x per read, saves at read `n`."""

    def __init__(self, n: int):
        self.n, self.i = n, 0

    def reset(self, seed=None):
        self.i = 0

    def read(self, robot_state):
        self.i += 1
        events = {TeleopEvent.START} if self.i == 1 else {TeleopEvent.SAVE} if self.i == self.n else set()
        target = np.r_[0.001 * self.i, 0.0, 0.2, 0.0, 0.0, 0.0]
        return TeleopCommand(target, 1000.0, frozenset(events))


def _collect_ten_ticks(env):
    rb = ReplayBuffer.in_memory()
    env._replay_buffer = rb
    summary = CollectionSummary()
    run_episode(env, StreamTeleop(10), 0, {"operator": "t"}, summary, seed=0, discard_failed=False, time_limit_s=60)
    return summary, rb


def test_every_episode_count_reaches_the_collection_summary():
    """Each count of EpisodeStats (each action count, each other field), summed over the episodes: none is lost."""
    stats = EpisodeStats()
    expected = {}
    for n, f in enumerate(fields(ActionCounts), start=1):
        setattr(stats.counts, f.name, n)
        expected[f.name] = 2 * n
    for n, f in enumerate((f for f in fields(EpisodeStats) if f.name != "counts"), start=100):
        setattr(stats, f.name, n)
        expected[f.name] = 2 * n
    summary = CollectionSummary()
    summary.add_episode(stats, 1.0, 2.0)
    summary.add_episode(stats, 1.0, 2.0)
    shown = summary.as_dict()
    assert {k: shown.get(k) for k in expected} == expected
    assert shown["control_rate_hz"] == expected["ticks"] / 2.0 and shown["wall_ticks_per_s"] == expected["ticks"] / 4.0


@pytest.mark.parametrize("wall", [False, True], ids=["sim_time", "wall_time"])
@pytest.mark.parametrize("latency", LATENCIES)
def test_collection_records_every_tick_under_any_latency(latency, wall):
    env, arm, _ = make_fake_env(latency=LatencyConfig(robot_action_s=latency), wall=wall)
    with env:
        summary, rb = _collect_ten_ticks(env)
    assert summary.saved == 1 and summary.stats.counts.executed == 10 and summary.stats.counts.dropped_stale == 0
    episode = rb.get_episode(0)
    np.testing.assert_allclose(episode["action"][:, 0], 0.001 * np.arange(1, 11), atol=1e-7)
    sent, at = np.array(arm.sent_at), np.array([c[2] for c in arm.commands])
    assert len(sent) == 10
    # one command per control tick, each for one period ahead (the arm then lags it by the latency);
    # on the wall clock each tick may come a little late on a loaded machine, never early
    if wall:
        assert abs(np.median(np.diff(sent)) - 0.1) < 0.01 and np.all(np.diff(sent) > 0.05)
        assert np.all(at - sent > 0) and np.all(at - sent <= 0.1 + 1e-3)
    else:
        np.testing.assert_allclose(np.diff(sent), 0.1, atol=1e-12)
        np.testing.assert_allclose(at - sent, 0.1, atol=1e-9)


@pytest.mark.parametrize("wall", [False, True], ids=["sim_time", "wall_time"])
@pytest.mark.parametrize("latency, lost", [(0.0, 0), (0.05, 1), (0.1, 1), (0.15, 2)])
def test_a_chunk_from_a_60ms_old_observation_loses_only_the_actions_already_too_late(latency, lost, wall):
    env, arm, _ = make_fake_env(latency=LatencyConfig(robot_action_s=latency), wall=wall)
    with env:
        env.reset()
        acts, _ = ramp(env, 8)
        obs_time = float(env.get_obs()["timestamp"][-1])
        env.clock.sleep_until(obs_time + 0.06) if wall else env.run_until(obs_time + 0.06)  # the policy thinks
        stamps = action_timestamps(obs_time, 8, env.control_period, 0.0)
        submitted = env.submit_actions(acts, stamps)
        assert submitted.kept.tolist() == list(range(lost, 8))
        assert submitted.counts.dropped_stale == lost
        env.run_until(stamps[-1] + 0.01)
        assert env.stats.counts.executed == 8 - lost and env.stats.counts.dropped_stale == lost
    at, sent = np.array([c[2] for c in arm.commands]), np.array(arm.sent_at)
    np.testing.assert_allclose(at, stamps[lost:] - latency)  # commanded `latency` ahead of each due time
    np.testing.assert_allclose([c[0][0] for c in arm.commands], acts[lost:, 0])
    assert np.all(sent < at) and np.all(at - sent <= 0.1 + (0.03 if wall else 1e-9))  # handed over in time


def test_submit_returns_at_once_and_a_newer_chunk_replaces_the_unsent_rest():
    env, arm, _ = make_fake_env(latency=LatencyConfig(robot_action_s=0.1), wall=True)
    with env:
        env.reset()
        first, _ = ramp(env, 8)
        now = env.clock.now()
        start = time.perf_counter()
        submitted = env.submit_actions(first, now + 0.1 + 0.1 * np.arange(1, 9))
        assert time.perf_counter() - start < 0.05 and len(submitted.kept) == 8
        time.sleep(0.35)  # the control thread sends while the caller does something else
        sent_before = len(arm.commands)
        assert 2 <= sent_before <= 6
        second = first.copy()
        second[:, 0] += 1.0  # recognisable (and clamped on the way to the robot)
        second[2, 0] = np.nan
        now = env.clock.now()
        newer = env.submit_actions(second, np.r_[now - 0.5, now + 0.1 + 0.1 * np.arange(1, 8)])
        assert newer.kept.tolist() == [1, 3, 4, 5, 6, 7]  # index 0 stale, index 2 non-finite
        assert newer.counts.superseded == 8 - sent_before
        assert newer.counts.rejected_nonfinite == 1 and newer.counts.dropped_stale == 1
        env.run_until(now + 1.0)
    xs = [c[0][0] for c in arm.commands]
    assert len(xs) == sent_before + 6
    assert all(x < 0.1 for x in xs[:sent_before]) and all(x > xs[sent_before - 1] for x in xs[sent_before:])


def test_a_failing_robot_in_the_control_thread_stops_the_arm_and_reaches_the_caller():
    env, arm, _ = make_fake_env(wall=True, fail_on_command=True)
    with pytest.raises(RuntimeError, match="control thread failed.*cable unplugged"):
        with env:
            env.reset()
            env.submit_actions(*ramp(env, 3))
            env.run_until(env.clock.now() + 0.3)
    assert arm.stops >= 1


@pytest.mark.parametrize("latency", [0.0, 0.1])
def test_the_simulated_arm_lags_its_commands_by_the_configured_latency(latency):
    cfg = compose_collect(["operator=t", "env.render=false", f"env.latency.robot_action_s={latency}"])
    with make_env(cfg.env, cfg.task) as env:
        env.reset(case=0, seed=0)
        x0 = env.robot_state().eef_pose[0]
        acts, stamps = ramp(env, 1, step=0.02)
        run_chunk(env, acts, stamps + latency)  # due one period + the latency from now
        moved_by_due = env.robot_state().eef_pose[0] - x0
        env.run_until(stamps[0] + latency + 0.3)
        settled = env.robot_state().eef_pose[0] - x0
    assert env.clock.now() == pytest.approx(0.4 + latency, abs=0.005)
    assert settled == pytest.approx(0.02, abs=0.002)
    assert moved_by_due == pytest.approx(0.02, abs=0.006)  # on target at the due time, not a latency late


def test_simulated_command_latency_delays_the_motion():
    moved = {}
    for latency in (0.0, 0.1):
        cfg = compose_collect(["operator=t", "env.render=false", f"env.latency.robot_action_s={latency}"])
        with make_env(cfg.env, cfg.task) as env:
            env.reset(case=0, seed=0)
            x0 = env.robot_state().eef_pose[0]
            env.robot.command(env.robot_state().eef_pose + [0.02, 0, 0, 0, 0, 0], 1000.0, env.clock.now() + 0.1)
            env.run_until(0.1)
            moved[latency] = env.robot_state().eef_pose[0] - x0
    assert moved[0.0] > 0.012 and abs(moved[0.1]) < 0.002


def test_homing_path_is_straight_and_respects_the_step_limits():
    start, goal = np.r_[0.2, 0.1, 0.3, 0.0, 0.0, 0.0], np.r_[0.0, 0.0, 0.2, 0.0, 0.0, 0.8]
    path = np.array(homing_path(start, goal, step_m=0.005, step_rad=0.05))
    np.testing.assert_allclose(path[-1], goal, atol=1e-9)
    steps = np.diff(np.vstack([start, path]), axis=0)
    assert np.linalg.norm(steps[:, :3], axis=1).max() <= 0.005 + 1e-9
    assert np.abs(steps[:, 5]).max() <= 0.05 + 1e-9 and len(path) == 49  # 0.2449 m / 5 mm; 0.8 rad / 0.05 = 16
    directions = steps[:, :3] / np.linalg.norm(steps[:, :3], axis=1, keepdims=True)
    np.testing.assert_allclose(directions, np.broadcast_to(directions[0], directions.shape), atol=1e-9)


def test_home_moves_the_arm_slowly_through_the_safety_path_and_opens_the_gripper():
    home = HomeConfig(pose=(0.0, 0.0, 0.2, 0.0, 0.0, 0.0), speed_m_s=0.05)
    env, arm, _ = make_fake_env(home=home, pose=(0.25, 0.1, 0.3, 0.0, 0.0, 0.3))
    arm.gripper = 2000.0
    with env:
        env.home()
    targets = np.array([c[0] for c in arm.commands])
    assert len(targets) >= 56  # 0.285 m at 5 mm per 0.1 s tick
    assert np.linalg.norm(np.diff(targets[:, :3], axis=0), axis=1).max() <= 0.005 + 1e-9
    np.testing.assert_allclose(arm.pose, home.pose, atol=1e-9)
    assert {c[1] for c in arm.commands} == {1000.0}  # open


class StuckArm(FakeArm):
    def command(self, target_pose, gripper_pwm, at_time):
        self.commands.append((np.asarray(target_pose, float), float(gripper_pwm), float(at_time)))


def test_home_raises_and_stops_when_the_arm_does_not_get_there():
    env, _, t = make_fake_env(home=HomeConfig(pose=(0.0, 0.0, 0.1, 0.0, 0.0, 0.0), timeout_s=1.0))
    env.robot = StuckArm(t)
    with pytest.raises(RuntimeError, match=r"not within 0.005 m .* of env.home.pose"):
        env.home()
    assert env.robot.stops == 1


def test_home_config_names_bad_values():
    with pytest.raises(ValueError, match="env.home.pose: expected 6 finite numbers"):
        HomeConfig(pose=(0.0, 0.1))
    with pytest.raises(ValueError, match="speeds must be > 0"):
        HomeConfig(pose=(0,) * 6, speed_m_s=0.0)


def test_before_each_hardware_trial_the_arm_goes_home_then_the_person_confirms(monkeypatch):
    from diffusion_framework.eval.evaluate import arrange_each_case
    from diffusion_framework.eval.sweep import TrialSpec
    from diffusion_framework.eval.votes import TrialKey

    env, arm, _ = make_fake_env(home=HomeConfig(pose=(0.0, 0.0, 0.25, 0.0, 0.0, 0.0)))
    prompts = []
    monkeypatch.setattr("builtins.input", lambda text: prompts.append((text, arm.pose.copy())))
    spec = TrialSpec(key=TrialKey("epoch=0001", 2, 0), attempt=1, seed=0, checkpoint=None, record_dir=None)
    with env:
        arrange_each_case(env)(spec)
    [(text, pose_when_asked)] = prompts
    assert "arrange case 2" in text
    np.testing.assert_allclose(pose_when_asked, [0.0, 0.0, 0.25, 0.0, 0.0, 0.0], atol=1e-9)  # home first


def test_the_simulated_arm_reports_its_state_late_by_the_configured_latency():
    """With env.latency.robot_obs_s the sim's state arrives that late, stamped on receipt (the env
    then subtracts the same figure); a reset forgets the previous episode's states."""
    seen = {}
    for obs_latency in (0.0, 0.05):
        cfg = compose_collect(["operator=t", "env.render=false", f"env.latency.robot_obs_s={obs_latency}"])
        with make_env(cfg.env, cfg.task) as env:
            for _ in range(2):  # the second episode must not see the first one's states
                env.reset(case=0, seed=0)
                robot, trace = env.robot, {}
                robot.command(robot.get_state().eef_pose + [0.03, 0, 0, 0, 0, 0], 1000.0, 0.3)
                for k in range(1, 101):  # every 4 ms physics step to 0.4 s
                    robot.step_until(0.004 * k)
                    state = robot.get_state()
                    trace[k] = (state.timestamp, state.eef_pose[0])
                seen.setdefault(obs_latency, []).append(trace)
    assert seen[0.05][0] == seen[0.05][1]
    fresh, late = seen[0.0][0], seen[0.05][0]
    assert all(late[k][0] == fresh[k][0] for k in late)  # stamped when received
    for k in range(20, 101):  # from 80 ms on, the late stream shows the newest state at least 50 ms old: 13 steps
        assert late[k][1] == fresh[k - 13][1]
    assert fresh[60][1] - fresh[47][1] > 0.003  # and that is a different state: the arm is moving then


def test_collect_py_on_the_real_env_path_records_every_tick(tmp_path):
    """`collect.py env=real` as a person runs it, with conf/env/real.yaml's own 10 Hz and 0.1 s latency:
    a Hydra-built arm adapter on unix time, two OpenCV cameras (video files), the keyboard teleop on a
    real pseudo-terminal, the env's control thread. Every tick between start and save is recorded."""
    import os
    import pty
    import subprocess
    import sys
    import threading

    import cv2

    from helpers_train import REPO_ROOT

    video = str(tmp_path / "scene.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    for k in range(300):
        writer.write(np.full((120, 160, 3), k % 256, np.uint8))
    writer.release()
    data = tmp_path / "real.zarr"
    master, slave = pty.openpty()
    cmd = [sys.executable, "collect.py", "env=real", "env.robot._target_=helpers_env.WallFakeArm",
           "camera@env.cameras=opencv", f"env.cameras.sources.camera_0={video}",
           f"env.cameras.sources.camera_1={video}", "task.image_size=[32,32]", "teleop=keyboard",
           "operator=alice", "n_episodes=1", f"dataset_path={data}", "progress=false",
           f"hydra.run.dir={tmp_path / 'hydra'}"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.join(REPO_ROOT, "tests"), REPO_ROOT])}
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=env)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, b"")), daemon=True)
    reader.start()
    try:
        deadline = time.time() + 120
        while not any(b"start episode" in line for line in lines) and time.time() < deadline:
            time.sleep(0.1)  # until the keyboard's help is printed: the terminal is about to enter cbreak mode
        time.sleep(1.0)
        os.write(master, b"n")  # start recording
        time.sleep(1.0)
        os.write(master, b"www")  # jog +x while recording
        time.sleep(1.0)
        os.write(master, b"v")  # save
        proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        proc.kill()
        os.close(master)
        os.close(slave)
    text = b"".join(lines).decode(errors="replace")
    assert proc.returncode == 0, text
    with ReplayBuffer.open(data) as rb:
        assert rb.n_episodes == 1, text
        episode, meta = rb.get_episode(0), rb.episode_meta(0)
    rows = len(episode["action"])
    assert 15 <= rows <= 30  # about 2 s at 10 Hz
    assert meta["action_counts"]["executed"] == rows and meta["action_counts"]["dropped_stale"] == 0
    assert meta["operator"] == meta["arranger"] == "alice"  # on hardware the operator arranges, unless arranger= says
    assert abs(np.median(np.diff(episode["timestamp"])) - 0.1) < 0.01
    assert episode["camera_0"].shape[1:] == (32, 32, 3)
    np.testing.assert_allclose(episode["action"][-1, 0] - episode["action"][0, 0], 0.03, atol=1e-6)  # three jogs
