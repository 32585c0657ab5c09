"""teleop=spacemouse over pyspacemouse with the HID device faked under it (easyhid's Enumeration):
integration, dead-band, axis map, buttons, clutch, stale and failing reads, a vanished device, a
missing package; and collect.py env=real robot=ur (faked RTDE) saving the faked motion."""
import sys
import threading
import time

import numpy as np
import pytest
from hydra.utils import instantiate

from diffusion_framework.common.optional import MissingExtraError
from diffusion_framework.common.rotation import rotation_distance
from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop.base import TeleopEvent
from diffusion_framework.env.teleop.spacemouse import SpaceMouseTeleopConfig
from helpers_devices import FakeSpaceMouseHID, FakeURArm, fake_hid_enumeration, fake_rtde

PWM = GripperPWM(1000, 2000)
HOME = RobotState(0.0, np.array([0.3, 0.0, 0.2, 0.0, 0.0, 0.0]), 1000.0)


@pytest.fixture
def hid(monkeypatch):
    import pyspacemouse.api

    device = FakeSpaceMouseHID()
    monkeypatch.setattr(pyspacemouse.api, "Enumeration", fake_hid_enumeration(device))
    return device


@pytest.fixture
def spacemouse(hid):
    """`make(**config)`: a started SpaceMouse teleop as teleop=spacemouse builds it (10 Hz), stopped after."""
    made = []

    def make(**kw):
        teleop = instantiate(SpaceMouseTeleopConfig(**kw), _partial_=True)(pwm=PWM, control_period=0.1)
        teleop.start()
        made.append(teleop)
        return teleop

    yield make
    for teleop in made:
        teleop.stop()


def reads(teleop, n: int, state=HOME):
    """The last of `n` reads, one every few ms (each integrates one control period), and all their events."""
    events = set()
    for _ in range(n):
        cmd = teleop.read(state)
        events |= cmd.events
        time.sleep(0.005)
    return cmd, events


def test_deflection_is_a_velocity_integrated_from_the_robot_pose_with_a_dead_band(hid, spacemouse):
    teleop = spacemouse(max_speed_m_s=0.2, dead_band=0.1)
    np.testing.assert_allclose(teleop.read(HOME).target_pose, HOME.eef_pose)  # starts where the robot is
    hid.deflect(x=0.05, z=-0.08)  # inside the dead-band
    time.sleep(0.05)
    np.testing.assert_allclose(reads(teleop, 5)[0].target_pose, HOME.eef_pose, atol=1e-12)
    hid.deflect(x=0.55, y=-1.0)
    time.sleep(0.05)
    cmd, _ = reads(teleop, 10)
    speed_x = (0.55 - 0.1) / 0.9 * 0.2  # rescaled past the band
    np.testing.assert_allclose(cmd.target_pose[:3], [0.3 + speed_x * 1.0, -0.2, 0.2], atol=1e-3)
    hid.deflect(yaw=0.5)
    time.sleep(0.05)
    turned = reads(teleop, 10)[0].target_pose
    assert rotation_distance(turned[3:], [0, 0, 0]) == pytest.approx(0.4 / 0.9 * 0.6, abs=5e-3)
    assert turned[5] > 0  # counter-clockwise seen from above: +yaw in the base frame
    teleop.reset()
    moved = RobotState(1.0, np.array([0.1, 0.1, 0.1, 0.0, 0.0, 0.0]), 1000.0)
    hid.deflect()
    time.sleep(0.05)
    np.testing.assert_allclose(teleop.read(moved).target_pose, moved.eef_pose)  # re-integrated from the robot


def test_the_axis_map_rotates_device_motion_into_the_base_frame(hid, spacemouse):
    quarter_turn = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # device +y (away) -> base -x
    teleop = spacemouse(max_speed_m_s=0.1, dead_band=0.0, axes_to_base=quarter_turn)
    hid.deflect(y=1.0)
    time.sleep(0.05)
    np.testing.assert_allclose(reads(teleop, 10)[0].target_pose[:3], [0.2, 0.0, 0.2], atol=1e-3)
    with pytest.raises(ValueError, match="orthogonal 3x3"):
        spacemouse(axes_to_base=[[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def test_gripper_toggles_or_holds_and_the_episode_button_starts_saves_and_discards(hid, spacemouse):
    teleop = spacemouse(long_press_s=0.3)
    hid.tap(0)
    time.sleep(0.03)
    assert teleop.read(HOME).gripper_pwm == 2000.0
    assert teleop.read(HOME).gripper_pwm == 2000.0  # stays closed
    hid.tap(0)
    hid.tap(1)  # a quick tap between two reads is not lost
    time.sleep(0.03)
    cmd = teleop.read(HOME)
    assert cmd.gripper_pwm == 1000.0 and cmd.events == {TeleopEvent.START}
    hid.tap(1)
    time.sleep(0.03)
    assert teleop.read(HOME).events == {TeleopEvent.SAVE}
    hid.press(1)
    _, events = reads(teleop, 80)  # held 0.4 s
    hid.press(1, down=False)
    time.sleep(0.03)
    _, after = reads(teleop, 3)
    assert events == {TeleopEvent.DISCARD} and after == set()  # the long press is not also a start
    teleop.stop()  # one reader per device
    hold = spacemouse(gripper_mode="hold")
    hid.press(0)
    time.sleep(0.03)
    assert hold.read(HOME).gripper_pwm == 2000.0
    hid.press(0, down=False)
    time.sleep(0.03)
    assert hold.read(HOME).gripper_pwm == 1000.0
    assert "gripper" in hold.help() and "discard" in hold.help()


def test_the_clutch_holds_and_resumes_from_where_the_arm_is(hid, spacemouse):
    teleop = spacemouse(clutch_button=1, episode_button=7, dead_band=0.0)
    hid.press(1)
    hid.deflect(x=1.0)
    time.sleep(0.05)
    assert reads(teleop, 5)[0].target_pose is None  # the arm holds while the clutch is held
    hid.deflect()
    hid.press(1, down=False)
    time.sleep(0.05)
    moved = RobotState(1.0, np.array([0.25, 0.05, 0.2, 0.0, 0.0, 0.0]), 1000.0)
    np.testing.assert_allclose(teleop.read(moved).target_pose, moved.eef_pose)


def test_stale_or_failing_reads_hold_the_arm_without_crashing(hid, spacemouse):
    teleop = spacemouse(dead_band=0.0)
    hid.period_s = 10.0  # the device stops repeating its deflection: a lagging link
    hid.deflect(x=1.0)
    time.sleep(0.25)
    np.testing.assert_allclose(reads(teleop, 5)[0].target_pose, HOME.eef_pose)  # older than 200 ms: hold
    hid.period_s = 0.008
    hid.failures = 20  # reads fail for a while (about 20 ms), then recover
    time.sleep(0.1)
    hid.deflect(x=1.0)
    time.sleep(0.05)
    assert reads(teleop, 5)[0].target_pose[0] > HOME.eef_pose[0]


def test_a_device_that_disappears_is_a_clear_error(hid, spacemouse):
    teleop = spacemouse(disconnect_s=0.2)
    teleop.read(HOME)
    hid.unplugged = True
    time.sleep(0.4)
    with pytest.raises(RuntimeError, match=r"SpaceMouse: reads failed for 0.2 s .*unplugged"):
        teleop.read(HOME)


def test_no_device_or_no_package_is_one_clear_line(monkeypatch, spacemouse):
    import pyspacemouse.api

    monkeypatch.setattr(pyspacemouse.api, "Enumeration", type("NoHID", (), {"find": lambda self: []}))
    with pytest.raises(RuntimeError, match="cannot open the SpaceMouse .*No connected or supported devices"):
        spacemouse()
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)
    with pytest.raises(MissingExtraError, match=r"^teleop=spacemouse needs pyspacemouse: pip install -e '\.\[spacemouse\]'$"):
        spacemouse()


def test_collect_on_a_ur_arm_with_a_spacemouse_saves_the_devices_motion(tmp_path, monkeypatch, hid):
    """collect.py's run_collect(env=real robot=ur teleop=spacemouse) on the faked RTDE and HID devices:
    tap start, push +x for a second, tap save; the saved actions follow the push."""
    import cv2
    import rtde_control
    import rtde_io
    import rtde_receive

    from diffusion_framework.data.replay_buffer import ReplayBuffer
    from diffusion_framework.env.collection import run_collect
    from helpers_env import compose_collect

    arm = FakeURArm(pose=(0.0, 0.0, 0.2, 0.0, 0.0, 0.0))
    control, receive, io = fake_rtde(arm)
    monkeypatch.setattr(rtde_control, "RTDEControlInterface", control)
    monkeypatch.setattr(rtde_receive, "RTDEReceiveInterface", receive)
    monkeypatch.setattr(rtde_io, "RTDEIOInterface", io)
    video = str(tmp_path / "scene.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    for k in range(200):
        writer.write(np.full((120, 160, 3), k % 256, np.uint8))
    writer.release()

    def operator():
        hid.opened.wait(30)
        time.sleep(0.5)
        hid.tap(1)  # start
        time.sleep(0.3)
        hid.deflect(x=1.0)
        time.sleep(1.0)
        hid.deflect()
        time.sleep(0.3)
        hid.tap(1)  # save

    thread = threading.Thread(target=operator, daemon=True)
    thread.start()
    data = tmp_path / "ur.zarr"
    cfg = compose_collect(["env=real", "robot@env.robot=ur", "env.robot.host=192.168.1.10", "env.robot.servo_hz=125",
                           "camera@env.cameras=opencv", f"env.cameras.sources.camera_0={video}",
                           f"env.cameras.sources.camera_1={video}", "task.image_size=[32,32]", "teleop=spacemouse",
                           "teleop.max_speed_m_s=0.1", "operator=alice", "n_episodes=1", f"dataset_path={data}",
                           "progress=false"])
    summary = run_collect(cfg)
    thread.join(timeout=5)
    assert summary.saved == 1
    with ReplayBuffer.open(data) as rb:
        action = rb.get_episode(0)["action"]
    assert 15 <= len(action) <= 30  # about 2 s at 10 Hz
    np.testing.assert_allclose(action[-1, 0] - action[0, 0], 0.1, atol=0.025)  # 1 s at 0.1 m/s (past the band: full)
    np.testing.assert_allclose(action[:, 1:3], [[0.0, 0.2]] * len(action), atol=1e-6)
    assert len(arm.servo_poses) > 100 and abs(arm.pose()[0] - action[-1, 0]) < 0.01  # the arm followed
