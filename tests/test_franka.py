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

from diffusion_framework.common.rotation import rotation_distance
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env import make_env
from diffusion_framework.env.collection import collect
from diffusion_framework.env.robots.franka import FrankaError, FrankaRobot, Segment
from diffusion_framework.env.teleop.base import Teleop, TeleopCommand, TeleopEvent
from helpers_env import compose_collect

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
    with pytest.raises(ImportError, match=r"pip install '\.\[franka\]'"):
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
            def __init__(self, done=True):
                self.done = done

            def wait(self, timeout):
                return self.done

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
                raise RuntimeError("libfranka: Move command aborted: motion aborted by reflex! [cartesian_reflex]")

        class Gripper:
            width, max_width = 0.08, 0.08

            def __init__(self, host):
                pass

            def move_async(self, width, speed):
                fake.hand.append(("move", round(width, 4)))
                return Future(done=fake.hand_done)

            def grasp_async(self, width, speed, force, epsilon_inner, epsilon_outer):
                fake.hand.append(("grasp", round(width, 4)))
                return Future(done=fake.hand_done)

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
    robot.command(pose, 2000.0, time.time() + 0.1)  # closed: grasp at 0 m
    robot.command(pose, 1500.0, time.time() + 0.1)  # half: grasp toward 4 cm (the fake hand is at 8)
    fake.hand_done = False
    robot.command(pose, 2000.0, time.time() + 0.1)  # sent: the last one was done
    robot.command(pose, 1000.0, time.time() + 0.1)  # hand busy: skipped, no waiting
    assert fake.hand == [("grasp", 0.0), ("grasp", 0.04), ("grasp", 0.0)]


def test_a_reflex_is_recovered_and_reported_as_one_line(fake_franky):
    fake, robot = fake_franky
    fake.in_control = False
    with pytest.raises(FrankaError) as err:
        robot.command(np.r_[0.5, 0.0, 0.4, DOWN], 1000.0, time.time() + 0.1)
    message = str(err.value)
    assert "franka 10.0.0.2" in message and "reflex" in message and "errors recovered" in message
    assert "\n" not in message and fake.recovered == 2 and len(fake.moves) == 2  # connect, then the restart
    robot.command(np.r_[0.5, 0.0, 0.4, DOWN], 1000.0, time.time() + 0.1)  # controlling again
