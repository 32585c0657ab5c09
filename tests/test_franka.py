"""robot=franka: the adapter against franky faked at its boundary, and end to end against a
franky-sim server (a MuJoCo FR3 speaking libfranka's protocol) through RobotEnv: the Robot contract,
collecting an episode, a policy rollout."""
import os
import subprocess
import sys
import time
import types

import cv2
import numpy as np
import pytest

from diffusion_framework.common.optional import MissingExtraError
from diffusion_framework.common.rotation import rotation_distance
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env import make_env, make_teleop
from diffusion_framework.env.collection import collect
from diffusion_framework.env.robots.franka import FrankaError, FrankaRobot
from diffusion_framework.env.robots.segment import Segment
from diffusion_framework.env.teleop.base import Teleop
from diffusion_framework.env.teleop.quest import QuestTeleopConfig
from helpers_env import compose_collect
from helpers_quest import DT, frames, line, message, transform, write

DOWN = [np.pi, 0.0, 0.0]  # the hand pointing down


def test_a_segment_reaches_its_end_at_its_time_and_holds_it():
    seg = Segment(np.r_[0.5, 0.0, 0.4, DOWN], np.r_[0.6, 0.0, 0.4, 0.0, 0.0, 0.0], 10.0, 11.0)
    mid, linear, angular = seg.sample(10.5)
    np.testing.assert_allclose(mid[:3], [0.55, 0.0, 0.4])
    assert rotation_distance(mid[3:], seg.start[3:]) == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(linear, [0.1, 0.0, 0.0])
    assert np.linalg.norm(angular) == pytest.approx(np.pi)
    end, linear, _ = seg.sample(12.0)
    np.testing.assert_allclose(end, seg.end)
    assert not linear.any()
    slow = Segment.hold(seg.start, 0.0).retarget(seg.start + [0.1, 0, 0, 0, 0, 0], 0.0, 0.1, 0.2, 1.0)
    assert slow.t1 == pytest.approx(0.5)  # 0.1 m at 0.2 m/s, not by 0.1 s


def test_without_franky_the_error_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "franky", None)
    with pytest.raises(MissingExtraError, match=r"^robot=franka needs franky: pip install -e '\.\[franka\]'$"):
        FrankaRobot(host="127.0.0.1").connect()


def test_an_unreachable_robot_is_one_line_naming_its_host():
    pytest.importorskip("franky")
    with pytest.raises(FrankaError) as err:
        FrankaRobot(host="127.0.0.1", realtime_kernel=False).connect()  # nothing listens on 127.0.0.1:1337
    assert "franka 127.0.0.1: cannot connect" in str(err.value) and "\n" not in str(err.value)


class _Fake:
    """franky faked at its boundary: records motions, references and hand commands."""

    def __init__(self):
        self.in_control, self.recovered, self.moves, self.references, self.hand = True, 0, [], [], []
        fake = self

        class Future:
            def wait(self, timeout):
                return fake.hand_done

        class Robot:
            def __init__(self, host, **kw):
                self.current_pose = types.SimpleNamespace(end_effector_pose=types.SimpleNamespace(
                    translation=np.array([0.5, 0.0, 0.4]), quaternion=np.array([1.0, 0.0, 0.0, 0.0])))
                self.translation_velocity_limit = self.rotation_velocity_limit = types.SimpleNamespace(get=lambda: 2.0)

            is_in_control = property(lambda self: fake.in_control)

            def move(self, motion, asynchronous):
                fake.moves.append(motion)
                fake.in_control = True

            def recover_from_errors(self):
                fake.recovered += 1
                return True

            def join_motion(self, timeout=None):
                if fake.in_control:
                    return True
                raise RuntimeError("libfranka: Move command aborted: motion aborted by reflex! [cartesian_reflex]")

        class Gripper:
            width, max_width = 0.08, 0.08

            def __init__(self, host):
                pass

            def move_async(self, width, speed):
                fake.hand.append(("move", round(width, 4)))
                return Future()

            def grasp_async(self, width, speed, force, epsilon_inner, epsilon_outer):
                fake.hand.append(("grasp", round(width, 4)))
                return Future()

        class Motion:
            def __init__(self, **kw):
                pass

            def set_reference(self, reference):
                fake.references.append(reference)

        self.hand_done = True
        self.module = types.SimpleNamespace(
            Robot=Robot, Gripper=Gripper, CartesianImpedanceTrackingMotion=Motion, TorqueStopMotion=Motion,
            RealtimeConfig=types.SimpleNamespace(Enforce="enforce", Ignore="ignore"),
            CartesianReference=lambda target, target_twist=None: (target, target_twist),
            Affine=lambda t, q: (np.asarray(t), np.asarray(q)), Twist=lambda v, w: (np.asarray(v), np.asarray(w)))


@pytest.fixture
def fake_franky(monkeypatch):
    fake = _Fake()
    monkeypatch.setitem(sys.modules, "franky", fake.module)
    robot = FrankaRobot(host="10.0.0.2", stream_hz=500.0)
    robot.connect()
    yield fake, robot
    robot.close()


def test_the_reference_streams_toward_the_target_by_its_time(fake_franky):
    fake, robot = fake_franky
    start = time.time()
    robot.command(np.r_[0.52, 0.0, 0.4, DOWN], 1000.0, start + 0.2)
    time.sleep(0.35)
    xs = [ref[0][0][0] for ref in fake.references]
    assert all(np.diff(xs) >= -1e-12) and xs[-1] == pytest.approx(0.52)
    assert any(0.505 < x < 0.515 for x in xs)  # passed through the middle on the way


def test_the_pwm_maps_onto_the_hand_and_a_busy_hand_is_not_waited_for(fake_franky):
    fake, robot = fake_franky
    pose = np.r_[0.5, 0.0, 0.4, DOWN]
    for pwm in (2000.0, 1500.0, 2000.0):  # closed: grasp at 0 m; half: toward 4 cm (the fake hand is at 8)
        robot.command(pose, pwm, time.time() + 0.1)
        time.sleep(0.05)
    fake.hand_done = False
    robot.command(pose, 1000.0, time.time() + 0.1)  # hand busy: not waited for ...
    time.sleep(0.05)
    assert fake.hand == [("grasp", 0.0), ("grasp", 0.04), ("grasp", 0.0)]
    fake.hand_done = True
    time.sleep(0.05)
    assert fake.hand[-1] == ("move", 0.08)  # ... but sent by the streaming thread once it is free


def test_a_reflex_is_recovered_and_reported_as_one_line(fake_franky):
    fake, robot = fake_franky
    fake.in_control = False
    with pytest.raises(FrankaError) as err:
        robot.command(np.r_[0.5, 0.0, 0.4, DOWN], 1000.0, time.time() + 0.1)
    message = str(err.value)
    assert "franka 10.0.0.2" in message and "reflex" in message and "errors recovered" in message
    assert "\n" not in message and fake.recovered == 2 and len(fake.moves) == 2  # connect, then the restart
    robot.command(np.r_[0.5, 0.0, 0.4, DOWN], 1000.0, time.time() + 0.1)  # controlling again


# ---- end to end against franky-sim ------------------------------------------------------------
@pytest.fixture(scope="module")
def franky_sim():
    """A franky-sim server (MuJoCo FR3 + hand, headless) on a loopback address of its own; its
    hostname and a function returning the server's CPU seconds so far."""
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
    host = f"127.0.{os.getpid() % 250 + 1}.{np.random.default_rng().integers(2, 250)}"
    cli = os.path.join(os.path.dirname(sys.executable), "franky-sim")
    proc = subprocess.Popen([cli, "-s", "mujoco", "--hostname", host], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "MUJOCO_GL": "osmesa"})
    lines, deadline = [], time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        lines.append(proc.stdout.readline())
        if "Connect to the server" in lines[-1]:
            break
    if proc.poll() is not None or "Connect to the server" not in lines[-1]:
        proc.kill()
        pytest.skip(f"franky-sim did not start on {host}: {''.join(lines)[-500:]}")

    def cpu_s() -> float:
        fields = open(f"/proc/{proc.pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    yield host, cpu_s
    proc.terminate()
    proc.wait(timeout=10)


def _franka_env(host: str, tmp_path, *overrides: str):
    """env=franka on the simulated arm, two OpenCV cameras on a video file."""
    video = str(tmp_path / "scene.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48))
    for k in range(300):
        writer.write(np.full((48, 64, 3), k % 256, np.uint8))
    writer.release()
    cfg = compose_collect(["env=franka", f"env.robot.host={host}", "env.robot.realtime_kernel=false",
                           "camera@env.cameras=opencv", f"env.cameras.sources.camera_0={video}",
                           f"env.cameras.sources.camera_1={video}", "task.image_size=[32,32]", "operator=t",
                           *overrides])
    return make_env(cfg.env, cfg.task, replay_buffer_path=str(tmp_path / "episodes.zarr"))


def _realtime(robot, seconds: float = 0.4) -> float:
    """franky-sim's simulated seconds per wall second, over `seconds`: below 1 on a loaded machine."""
    sim0, wall0 = robot._robot.state.time.to_sec(), time.time()
    time.sleep(seconds)
    return (robot._robot.state.time.to_sec() - sim0) / (time.time() - wall0)


@pytest.mark.franky_sim
def test_franky_sim_the_robot_contract(franky_sim):
    """Connect; the state is finite and moves; a target 5 cm away is within 10 mm at its at_time
    (and 4 mm 0.5 s later); the hand follows the PWM; stop holds the arm. On a loaded machine the
    simulation runs slower than the wall clock the targets are timed on: the arm then lags its
    setpoints by 1/realtime times as much wall time, so the error allowed at at_time and the waits
    are scaled by that factor (the simulated arm gets the simulated time a real one would)."""
    host, cpu_s = franky_sim
    robot = FrankaRobot(host=host, realtime_kernel=False)
    robot.connect()
    try:
        realtime = _realtime(robot)
        assert realtime > 0.2, f"franky-sim ran at {realtime:.2f}x real time: too loaded a machine to time an arm"
        slack = 1.0 / min(realtime, 1.0)
        start, cpu0, wall0 = robot.get_state(), cpu_s(), time.time()
        assert np.all(np.isfinite(start.eef_pose)) and abs(start.timestamp - time.time()) < 0.1
        target = start.eef_pose + [0.04, 0.02, -0.02, 0, 0, 0]
        at_time = time.time() + 1.0
        robot.command(target, 1000.0, at_time)
        time.sleep(at_time - time.time())
        at_due = robot.get_state().eef_pose
        time.sleep(0.5 * slack)
        settled = robot.get_state().eef_pose
        error_mm = [1e3 * np.linalg.norm(p[:3] - target[:3]) for p in (at_due, settled)]
        print(f"tracking error at at_time {error_mm[0]:.1f} mm, 0.5 s later {error_mm[1]:.1f} mm, server CPU "
              f"{(cpu_s() - cpu0) / (time.time() - wall0):.2f} cores, simulated s per wall s {realtime:.2f}")
        assert error_mm[0] < 10 * slack and error_mm[1] < 4 and rotation_distance(settled[3:], target[3:]) < 0.02
        for pwm, closure in ((2000.0, 1.0), (1500.0, 0.5), (1000.0, 0.0)):
            robot.command(settled, pwm, time.time() + 0.1)
            time.sleep(1.5 * slack)
            assert robot.pwm.to_closure(robot.get_state().gripper_pwm) == pytest.approx(closure, abs=0.05)
        robot.command(settled + [0.0, -0.05, 0.0, 0, 0, 0], 1000.0, time.time() + 1.0)
        time.sleep(0.3)
        robot.stop()
        stopped = robot.get_state().eef_pose
        time.sleep(0.8 * slack)
        assert np.linalg.norm(robot.get_state().eef_pose[:3] - stopped[:3]) < 0.006  # no further toward the target
    finally:
        robot.close()


def _quest_sweep(env, tmp_path, lead_s: float = 6.0):
    """teleop=quest replaying a capture: the controller at rest while the arm homes (`lead_s`), A
    (start), 16 cm along the robot's +y in 2 s with the trigger pulled half way, rest, A (save)."""
    c0 = np.array([0.0, 1.0, 0.0])
    move = np.array(QuestTeleopConfig().headset_to_base).T @ [0.0, 0.16, 0.0]  # the robot's +y, headset frame
    t = lead_s
    lines = frames(0.0, t, transform(c0)) + frames(t, t + 0.2, transform(c0), pressed=("A",))
    lines += [line(t + 0.2 + s, message(transform(c0 + s / 2 * move), trigger=s / 4)) for s in np.arange(0, 2.0, DT)]
    lines += frames(t + 2.2, t + 3.2, transform(c0 + move), trigger=0.5)
    lines += frames(t + 3.2, t + 3.4, transform(c0 + move), pressed=("A",), trigger=0.5)
    lines += frames(t + 3.4, t + 8.0, transform(c0 + move), trigger=0.5)
    return make_teleop(compose_collect(["operator=t", "teleop=quest", f"teleop.source={write(tmp_path, lines)}"]).teleop,
                       env)


def _collect_one(env, teleop: Teleop):
    """One episode through collect() with `teleop`; the saved episode."""
    summary = collect(env, teleop, 1, "alice", progress=False)
    assert summary.saved == 1, summary.as_dict()
    with ReplayBuffer.open(env._replay_buffer.path) as rb:
        return rb.get_episode(0), rb.episode_meta(0)


@pytest.mark.franky_sim
def test_franky_sim_collecting_an_episode_through_robot_env(franky_sim, tmp_path):
    """collect() homes the arm, records the replayed stream at 10 Hz; the saved actions are the
    stream and the saved states follow it (2-4 ticks behind: the due time is 0.2 s ahead)."""
    host, _ = franky_sim
    with _franka_env(host, tmp_path) as env:
        episode, meta = _collect_one(env, _quest_sweep(env, tmp_path))
    actions, states = episode["action"], episode["robot_eef_pose"]
    np.testing.assert_allclose(actions[0, :3], [0.5, 0.0, 0.4], atol=0.006)  # started at env.home.pose
    assert 28 <= len(actions) <= 36 and meta["action_counts"]["dropped_stale"] == 0  # 3.2 s at 10 Hz
    np.testing.assert_allclose(actions[-1, :3] - actions[0, :3], [0.0, 0.16, 0.0], atol=0.002)  # the controller's sweep
    assert np.all(np.diff(actions[:, 1]) >= -1e-9) and np.ptp(actions[:, 3:6], axis=0).max() < 1e-6
    pwm = env.robot.pwm
    assert actions[0, 6] == pwm.open_us and actions[-1, 6] == pytest.approx(pwm.from_closure(0.5), abs=1.0)  # trigger half way
    moved = states[-1, 1] - states[0, 1]
    assert 0.15 < moved < 0.17, moved  # the arm followed the 16 cm sweep
    np.testing.assert_allclose(states[-1, :3], actions[-1, :3], atol=0.006)
    assert abs(np.median(np.diff(episode["timestamp"])) - 0.1) < 0.01


class ChunkPolicy:
    """A stand-in policy: from the last observed pose, 8 actions 5 mm apart in +x, gripper open."""

    n_obs_steps, device = 2, "cpu"

    def __init__(self):
        self.calls = 0

    def predict_action(self, batch, generator=None):
        import torch

        self.calls += 1
        state = batch["state"][0, -1].numpy().astype(np.float64)
        chunk = np.tile(state, (8, 1))
        chunk[:, 0] += 0.005 * np.arange(1, 9)
        chunk[:, 6] = 1000.0
        return {"action": torch.from_numpy(chunk[None]).float()}


@pytest.mark.franky_sim
def test_franky_sim_a_policy_rollout_drives_the_arm(franky_sim, tmp_path):
    """eval's run_rollout on env=franka: chunks arrive and run, few actions go stale, the arm follows
    them and holds still once the last one is due."""
    from diffusion_framework.eval.rollout import RolloutConfig, run_rollout

    host, _ = franky_sim
    shape_meta = {"obs": {"state": {"type": "low_dim", "keys": ["robot_eef_pose", "robot_gripper_pwm"],
                                    "shape": [7]}}, "action": {"shape": [7]}}
    policy = ChunkPolicy()
    with _franka_env(host, tmp_path) as env:
        env.home()
        start = env.robot_state().eef_pose
        result = run_rollout(env, policy, shape_meta, 0, RolloutConfig(time_limit_s=3.0, actions_per_inference=4,
                                                                       record_video=False), seed=0)
        time.sleep(0.5)  # the last action sent is due 0.2 s after the rollout
        end = env.robot.get_state().eef_pose
        time.sleep(0.5)
        assert np.linalg.norm(env.robot.get_state().eef_pose[:3] - end[:3]) < 0.002  # holds there
    counts = result.summary
    print(f"rollout: {policy.calls} chunks, {counts}")
    assert policy.calls >= 5 and counts["executed"] >= 20
    # at most each chunk's first action: due one period after its observation, which the cameras'
    # 0.1 s latency_s makes a period old when the chunk arrives
    assert counts["dropped_stale"] <= policy.calls
    assert end[0] - start[0] > 0.05  # about 5 mm a tick for 3 s, less the lag
    assert not env.robot._robot  # closed: the controller ramped down and released
