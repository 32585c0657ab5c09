"""RobotEnv: timestamped execution, drops, NaN rejection, stop on error, obs alignment, recording."""
import os

import numpy as np
import pytest

from diffusion_framework.common.clock import SimClock
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env import make_env
from diffusion_framework.env.cameras.base import Camera, Frame
from diffusion_framework.env.tick_sinks import TickSink
from diffusion_framework.env.env import send_target
from diffusion_framework.env.safety import SafetyLimits, UnsafeActionError
from helpers_env import ManualTime, compose_collect, make_fake_env, ramp, run_chunk


class LaggingCamera(Camera):
    """Frames stamped `lag` seconds before they are read; pixel value = index of the read."""

    def __init__(self, time: ManualTime, lag: float):
        self.time, self.lag, self.n, self.resolution = time, lag, 0, (4, 5)

    def start(self):
        pass

    def read(self):
        self.n += 1
        return Frame(self.time.now() - self.lag, np.full((4, 5, 3), self.n % 256, np.uint8))

    def stop(self):
        pass


def test_actions_run_at_their_timestamps():
    env, arm, t = make_fake_env()
    env.reset()
    acts, ts = ramp(env, 4)
    counts = run_chunk(env, acts, ts)
    assert counts == {"executed": 4, "dropped_stale": 0, "dropped_horizon": 0, "rejected_nonfinite": 0, "superseded": 0}
    np.testing.assert_allclose([c[2] for c in arm.commands], ts)
    assert t.now() == pytest.approx(ts[-1])
    np.testing.assert_allclose(arm.pose[0], 0.04)


def test_stale_and_beyond_horizon_actions_are_dropped_and_accumulated():
    env, arm, t = make_fake_env(action_horizon_s=1.0)
    env.reset()
    t.t = 2.0
    acts = np.tile(np.r_[env.robot_state().eef_pose, 1500.0], (4, 1))
    counts = run_chunk(env, acts, np.array([1.5, 2.0, 2.1, 3.5]))
    assert counts == {"executed": 1, "dropped_stale": 2, "dropped_horizon": 1, "rejected_nonfinite": 0, "superseded": 0}
    run_chunk(env, acts[:1], np.array([0.0]))
    assert env.stats.counts.dropped_stale == 3 and env.stats.counts.executed == 1


def test_nan_is_rejected_and_the_arm_holds_then_raises_past_the_limit():
    """A non-finite action is never sent; a teleop target that was (a one-action chunk with nothing kept) leaves the
    arm stopped for its tick; past the episode's limit the env raises and stops the arm."""
    env, arm, t = make_fake_env(safety=SafetyLimits(max_nonfinite_per_episode=2))
    env.reset()
    pose0 = arm.pose.copy()
    bad = np.full((1, 7), np.nan)
    counts = run_chunk(env, bad, np.array([0.1]))
    assert counts["rejected_nonfinite"] == 1 and counts["executed"] == 0
    assert arm.commands == [] and arm.stops == 0
    np.testing.assert_array_equal(arm.pose, pose0)
    submitted = send_target(env, bad[0])
    assert len(submitted.kept) == 0 and submitted.counts.rejected_nonfinite == 1
    assert arm.commands == [] and arm.stops == 1
    assert t.now() == pytest.approx(2 * env.control_period)  # held still for one period each
    with pytest.raises(UnsafeActionError, match="max_nonfinite_per_episode=2"):
        run_chunk(env, bad, np.array([0.3]))
    assert arm.stops == 2


def test_robot_error_stops_the_robot_and_propagates():
    env, arm, _ = make_fake_env(fail_on_command=True)
    env.reset()
    with pytest.raises(ConnectionError):
        run_chunk(env, *ramp(env, 2))
    assert arm.stops == 1


def test_context_manager_stops_on_error():
    env, arm, _ = make_fake_env()
    with pytest.raises(KeyError):
        with env:
            env.reset()
            raise KeyError("boom")
    assert arm.stops >= 1


def test_targets_are_clamped_on_the_way_to_the_robot():
    env, arm, _ = make_fake_env(safety=SafetyLimits(workspace_high=(0.3, 0.35, 0.25), max_translation_per_step=0.02))
    env.reset()
    far = np.r_[0.5, 0.0, 0.9, 0, 0, 0, 5000.0]
    run_chunk(env, far[None], np.array([0.1]))
    target, pwm, _ = arm.commands[-1]
    assert np.linalg.norm(target[:3] - [0, 0, 0.2]) == pytest.approx(0.02)
    assert target[2] <= 0.25 and pwm == 2000.0  # PWM clipped to the servo range


def test_obs_aligns_robot_state_to_each_frame_capture_time():
    env, arm, t = make_fake_env(cameras=lambda t: {"camera_0": LaggingCamera(t, 0.05),
                                                   "camera_1": LaggingCamera(t, 0.0)})
    env.reset()
    obs = env.get_obs(3)
    assert obs["camera_0"].shape == (3, 4, 5, 3) and obs["robot_eef_pose"].shape == (3, 6)
    assert obs["robot_gripper_pwm"].shape == (3, 1) and obs["timestamp"].dtype == np.float64
    run_chunk(env, *ramp(env, 4))
    obs = env.get_obs(3)
    # ticks at 0.0 .. 0.4 (x = 0.00 .. 0.04); camera_0 frames lag 50 ms, so the frame read at tick k
    # was captured between ticks k-1 and k and the aligned state is the one of tick k-1
    np.testing.assert_allclose(obs["timestamp"], [0.15, 0.25, 0.35])
    np.testing.assert_allclose(obs["robot_eef_pose"][:, 0], [0.01, 0.02, 0.03], atol=1e-9)
    np.testing.assert_array_equal(obs["camera_0"][:, 0, 0, 0], [3, 4, 5])
    np.testing.assert_array_equal(obs["camera_1"][:, 0, 0, 0], [2, 3, 4])  # newest at or before each time


def _record_ramp(camera, case: int = 0):
    """Record and save one episode of a 5-action ramp seen by `camera(time)`; the buffer and the env."""
    rb = ReplayBuffer.in_memory()
    env, _, _ = make_fake_env(cameras=lambda t: {"camera_0": camera(t)}, replay_buffer=rb)
    env.reset(case=case)
    env.start_episode({"operator": "alice"})
    run_chunk(env, *ramp(env, 5))
    assert env.end_episode(save=True, success=True) == 0
    return rb, env


def test_recording_and_saving_one_episode_in_memory():
    rb, env = _record_ramp(lambda t: LaggingCamera(t, 0.0), case=2)
    ep, meta = rb.get_episode(0), rb.episode_meta(0)
    assert ep["action"].shape == (5, 7) and ep["camera_0"].shape == (5, 4, 5, 3)
    np.testing.assert_allclose(ep["timestamp"], np.arange(5) * 0.1, atol=1e-12)
    np.testing.assert_allclose(ep["action"][:, 0], 0.01 * np.arange(1, 6), rtol=1e-6)
    np.testing.assert_allclose(ep["robot_eef_pose"][:, 0], 0.01 * np.arange(5), atol=1e-7)  # state at send time
    assert meta["operator"] == "alice" and meta["case"] == 2 and meta["success"] is True
    assert meta["fps"] == 10.0 and meta["action_counts"]["executed"] == 5
    env.start_episode({"operator": "alice"})
    run_chunk(env, *ramp(env, 2))
    assert env.end_episode(save=False) is None and rb.n_episodes == 1


def test_sim_env_state_only_moves_the_arm_deterministically():
    cfg = compose_collect(["operator=t", "env.render=false"])
    poses = []
    for _ in range(2):
        with make_env(cfg.env, cfg.task) as env:
            env.reset(case=1, seed=3)
            obs = env.get_obs(2)
            assert "camera_0" not in obs and obs["robot_eef_pose"].shape == (2, 6)
            start = env.robot_state().eef_pose.copy()
            acts, ts = ramp(env, 10, step=0.01)
            run_chunk(env, acts, ts)
            assert env.clock.now() == pytest.approx(1.0, abs=0.005)
            assert env.robot_state().eef_pose[0] - start[0] == pytest.approx(0.1, abs=0.01)
            assert env.is_success() is False
            poses.append(env.get_obs()["robot_eef_pose"])
    np.testing.assert_array_equal(poses[0], poses[1])


def test_camera_setup_override_moves_the_global_camera_and_is_recorded():
    images, setups = {}, ("sim", "sim_side", "sim_left", "sim_low")  # four named placements
    for setup in setups:
        cfg = compose_collect(["operator=t", f"camera@env.cameras={setup}", "task.image_size=[32,32]"])
        with make_env(cfg.env, cfg.task) as env:
            obs = env.reset(case=0, seed=0)
            env.start_episode({"operator": "t"})
            assert env._recording.meta["camera_setup"] == cfg.env.cameras.setup
            images[setup] = obs
    assert len({compose_collect(["operator=t", f"camera@env.cameras={s}"]).env.cameras.setup for s in setups}) == 4
    for setup in setups[1:]:
        assert np.abs(images["sim"]["camera_0"].astype(int) - images[setup]["camera_0"]).mean() > 5, setup
        np.testing.assert_array_equal(images["sim"]["camera_1"], images[setup]["camera_1"])  # wrist unchanged
        assert images[setup]["camera_0"].std() > 10, setup  # a scene, not a blank frame


def test_factory_builds_the_keyboard_teleop_and_names_bad_types():
    from diffusion_framework.env.teleop.keyboard import KeyboardTeleop
    from diffusion_framework.env import make_teleop

    cfg = compose_collect(["operator=t", "env.render=false", "teleop=keyboard"])
    with make_env(cfg.env, cfg.task) as env:
        assert isinstance(make_teleop(cfg.teleop, env), KeyboardTeleop)
        with pytest.raises(KeyError, match="teleop config: missing key '_target_'"):
            make_teleop({"type": "vr"}, env)
    with pytest.raises(ValueError, match=r"env.robot: expected the simulated arm \(robot=sim\), got \{'type': 'ur5'\}"):
        make_env({**cfg.env, "robot": {"type": "ur5"}}, cfg.task)


def test_clocks():
    import time

    from diffusion_framework.common.clock import WallClock

    t = ManualTime(1.0)
    clock = SimClock(t.now, t.advance_to)
    clock.sleep_until(0.5)  # the past: nothing happens
    assert clock.now() == 1.0
    clock.sleep_until(1.3)
    assert clock.now() == 1.3
    wall = WallClock()
    target = wall.now() + 0.02
    wall.sleep_until(target)
    assert wall.now() >= target and abs(wall.now() - time.time()) < 0.5  # never early; unix time


def test_get_obs_feeds_the_policy_obs_conversion():
    from diffusion_framework.data.obs import raw_obs_to_policy_obs

    cfg = compose_collect(["operator=t", "task.image_size=[24,32]"])
    with make_env(cfg.env, cfg.task) as env:
        env.reset(case=0, seed=0)
        run_chunk(env, *ramp(env, 3))
        obs = raw_obs_to_policy_obs(env.get_obs(2), cfg.task.shape_meta)
    assert obs["camera_0"].shape == (2, 3, 24, 32) and obs["state"].shape == (2, 7)
    assert 0.0 <= obs["camera_1"].min() and obs["camera_1"].max() <= 1.0


def test_recorded_rows_match_what_get_obs_showed_at_each_tick():
    rb = ReplayBuffer.in_memory()
    env, arm, _ = make_fake_env(cameras=lambda t: {"camera_0": LaggingCamera(t, 0.05)}, replay_buffer=rb)
    env.reset(case=0)
    env.start_episode({"operator": "alice"})
    seen = []
    for _ in range(4):
        obs = env.get_obs()
        seen.append((obs["timestamp"][-1], obs["robot_eef_pose"][-1, 0], obs["camera_0"][-1, 0, 0, 0]))
        run_chunk(env, *ramp(env, 1))
    env.end_episode(save=True, success=False)
    ep = rb.get_episode(0)
    np.testing.assert_allclose(ep["timestamp"], np.arange(4) * 0.1, atol=1e-12)  # when each action was commanded
    np.testing.assert_allclose([s[0] for s in seen][1:], np.arange(1, 4) * 0.1 - 0.05)  # its frames' capture times
    np.testing.assert_allclose(ep["robot_eef_pose"][:, 0], [s[1] for s in seen])
    np.testing.assert_array_equal(ep["camera_0"][:, 0, 0, 0], [s[2] for s in seen])


class StalledCamera(LaggingCamera):
    """Delivers the same frame (captured at 0) on every read, as a camera that froze."""

    def read(self):
        return Frame(0.0, np.zeros((4, 5, 3), np.uint8))


def test_a_stalled_camera_repeats_its_frame_but_the_episode_still_saves():
    rb, env = _record_ramp(lambda t: StalledCamera(t, 0.0))
    ep = rb.get_episode(0)
    assert len(ep["timestamp"]) == 5 and np.all(np.diff(ep["timestamp"]) > 0)
    assert env.stats.repeated_frames >= 4


class SpySink(TickSink):
    """Keeps what it is given: the ticks (with their replace flag) and how it was closed."""

    def __init__(self):
        self.ticks, self.closed = [], []

    def add(self, tick, replaces_last):
        self.ticks.append((tick, replaces_last))

    def close(self, meta):
        self.closed.append(meta)
        return len(self.ticks)


def test_each_tick_goes_once_to_every_sink_and_a_discard_reaches_them_all():
    rb = ReplayBuffer.in_memory()
    env, _, _ = make_fake_env(cameras=lambda t: {"camera_0": LaggingCamera(t, 0.0)}, replay_buffer=rb)
    env.reset(case=0)
    spy = SpySink()
    env.start_episode({"operator": "alice"}, sinks=[spy])
    run_chunk(env, *ramp(env, 3))
    send_target(env, env.hold_action())  # one more tick, then the same instant again: it replaces that one
    send_target(env, env.hold_action())
    assert env.end_episode(save=True) == 0
    kept = [tick for tick, replaces in spy.ticks if not replaces]
    assert [replaces for _, replaces in spy.ticks].count(True) <= 1 and spy.closed[0]["operator"] == "alice"
    ep = rb.get_episode(0)
    np.testing.assert_array_equal(ep["timestamp"], [t.timestamp for t in kept])
    np.testing.assert_array_equal(ep["camera_0"], np.stack([t.frames["camera_0"].rgb for t in kept]))
    again = SpySink()
    env.start_episode({"operator": "alice"}, sinks=[again])
    run_chunk(env, *ramp(env, 2))
    assert env.end_episode(save=False) is None and again.closed == [None] and rb.n_episodes == 1


def test_camera_videos_stream_each_kept_tick_and_leave_nothing_when_discarded(tmp_path):
    import av

    from diffusion_framework.env.tick_sinks import Tick
    from diffusion_framework.eval.recording import CameraVideos

    def tick(k):
        return Tick(0.1 * k, None, {"camera_0": Frame(0.1 * k, np.full((6, 8, 3), 20 * k, np.uint8))}, np.zeros(7))

    videos = CameraVideos(str(tmp_path / "kept"), fps=10.0)
    for k in range(5):
        videos.add(tick(k), replaces_last=False)
    videos.add(tick(4), replaces_last=True)
    assert videos.close({"success": True}) == {"camera_0": "camera_0.mp4"} == videos.written
    with av.open(str(tmp_path / "kept" / "camera_0.mp4")) as f:
        means = [frame.to_ndarray(format="rgb24").mean() for frame in f.decode(video=0)]
    assert len(means) == 5 and np.all(np.diff(means) > 10)  # one frame per kept tick, in order
    dropped = CameraVideos(str(tmp_path / "dropped"), fps=10.0)
    dropped.add(tick(0), replaces_last=False)
    assert dropped.close(None) == {} and os.listdir(tmp_path / "dropped") == []


def test_the_sim_gripper_reports_its_measured_or_its_commanded_pwm():
    """gripper_state=measured reads the PWM back from the fingers (they lag a close command);
    commanded reports the command itself, so the state does not show whether the fingers got there."""
    reported = {}
    for mode in ("measured", "commanded"):
        cfg = compose_collect(["operator=t", "env.render=false", f"env.robot.gripper_state={mode}"])
        with make_env(cfg.env, cfg.task) as env:
            env.reset(case=0, seed=0)
            close = np.r_[env.robot_state().eef_pose, env.robot.pwm.closed_us]
            send_target(env, close)  # one tick: the fingers have only begun to close
            reported[mode] = env.robot_state().gripper_pwm
    assert reported["commanded"] == 2000.0 and reported["measured"] < 1999.0  # still closing after one tick
    with pytest.raises(Exception, match="gripper_state: expected one of"):
        cfg = compose_collect(["operator=t", "env.render=false", "env.robot.gripper_state=force"])
        make_env(cfg.env, cfg.task)
