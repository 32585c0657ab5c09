"""Teleop: the keyboard key map (no terminal needed), the clutch, absolute-pose mapping, the expert."""
import numpy as np
import pytest
from hydra.utils import instantiate

from diffusion_framework.common.rotation import rotation_distance
from diffusion_framework.env.robots.base import GripperPWM, RobotState
from diffusion_framework.env.teleop.base import ClutchedPoseMapper, TeleopEvent
from diffusion_framework.env.teleop.keyboard import KeyboardState, KeyboardTeleopConfig, keys_to_command
from diffusion_framework.env.teleop.scripted import ScriptedTeleopConfig
from helpers_env import sim_world

PWM = GripperPWM(1000, 2000)


def keyboard(stream=None, **kw):
    """The keyboard teleop as teleop=keyboard builds it (its config's defaults, `kw` changed)."""
    return instantiate(KeyboardTeleopConfig(**kw), _partial_=True)(pwm=PWM, control_period=0.1, stream=stream)


def state(pose=(0.0, 0.0, 0.2, 0.0, 0.0, 0.0)):
    return RobotState(0.0, np.asarray(pose, float), 1000.0)


def test_jog_keys_move_the_target_in_world_axes():
    ks = KeyboardState()
    cmd = keys_to_command("wwa", ks, state(), PWM, step_m=0.01)
    np.testing.assert_allclose(cmd.target_pose[:3], [0.02, 0.01, 0.2])
    cmd = keys_to_command("ssdrf", ks, state(), PWM, step_m=0.01)
    np.testing.assert_allclose(cmd.target_pose[:3], [0.0, 0.0, 0.2], atol=1e-12)
    cmd = keys_to_command("qq", ks, state(), PWM, step_rad=0.1)
    np.testing.assert_allclose(cmd.target_pose[3:], [0, 0, 0.2], atol=1e-12)
    cmd = keys_to_command("i", ks, state(), PWM, step_rad=0.1)
    assert rotation_distance(cmd.target_pose[3:], [0, 0, 0.2]) == pytest.approx(0.1)


def test_gripper_keys_and_events():
    ks = KeyboardState()
    assert keys_to_command("c", ks, state(), PWM).gripper_pwm == 2000.0
    assert keys_to_command("", ks, state(), PWM).gripper_pwm == 2000.0  # stays closed
    assert keys_to_command("o", ks, state(), PWM).gripper_pwm == 1000.0
    cmd = keys_to_command("nvxyQ", ks, state(), PWM)
    assert cmd.events == {TeleopEvent.START, TeleopEvent.SAVE, TeleopEvent.DISCARD, TeleopEvent.SUCCESS,
                          TeleopEvent.QUIT}
    assert keys_to_command("", ks, state(), PWM).events == frozenset()


def test_clutch_holds_then_resumes_from_the_actual_pose():
    ks = KeyboardState()
    keys_to_command("w", ks, state(), PWM)
    assert keys_to_command(" ww", ks, state(), PWM).target_pose is None  # jogs ignored while held
    moved = state((0.05, 0.05, 0.1, 0, 0, 0))
    cmd = keys_to_command(" ", ks, moved, PWM)
    np.testing.assert_allclose(cmd.target_pose, moved.eef_pose)


def test_keyboard_teleop_refuses_a_non_terminal(tmp_path):
    with open(tmp_path / "stdin.txt", "w+") as f:
        with pytest.raises(RuntimeError, match="interactive terminal"):
            keyboard(stream=f).start()
    assert "clutch" in keyboard().help()


def test_clutched_pose_mapper_follows_relative_motion_and_reanchors():
    m = ClutchedPoseMapper()
    robot = np.array([0.1, 0.0, 0.2, 0, 0, 0])
    dev0 = np.array([1.0, 1.0, 1.0, 0, 0, 0.3])
    np.testing.assert_allclose(m.update(dev0, False, robot), robot, atol=1e-12)
    out = m.update(dev0 + [0.05, 0, -0.02, 0, 0, 0], False, robot)
    np.testing.assert_allclose(out[:3], [0.15, 0.0, 0.18])
    assert m.update(dev0 + [0.5, 0.5, 0, 0, 0, 0], True, robot) is None  # clutch: operator repositions
    held = out.copy()
    out2 = m.update(dev0 + [0.5, 0.5, 0, 0, 0, 0], False, held)  # re-anchored: no jump on release
    np.testing.assert_allclose(out2, held, atol=1e-12)
    rotated = m.update(dev0 + [0.5, 0.5, 0, 0, 0, 0.2], False, held)
    assert rotation_distance(rotated[3:], held[3:]) == pytest.approx(0.2, abs=1e-9)


def test_scripted_teleop_starts_commands_and_saves_when_done():
    world = sim_world("pick_place")
    world.reset(0, seed=0)
    tele = instantiate(ScriptedTeleopConfig(), _partial_=True)(world=world, pwm=PWM, control_period=0.1)
    tele.reset(seed=0)
    first = tele.read(state())
    assert TeleopEvent.START in first.events and first.target_pose.shape == (6,)
    events, pwms = set(), set()
    for _ in range(400):
        cmd = tele.read(state())
        world.sim.set_eef_target(cmd.target_pose[:3], cmd.target_pose[3:], world.sim.time + 0.1)
        world.sim.set_finger_opening((1 - PWM.to_closure(cmd.gripper_pwm)) * 0.045)
        world.sim.step_until(world.sim.time + 0.1)
        events |= cmd.events
        pwms.add(cmd.gripper_pwm)
        if TeleopEvent.SAVE in cmd.events:
            break
    assert TeleopEvent.SAVE in events and TeleopEvent.START not in events
    assert pwms == {1000.0, 2000.0} and world.is_success()


def test_keyboard_teleop_reads_a_real_pseudo_terminal_without_blocking():
    import os
    import pty

    master, slave = pty.openpty()
    with os.fdopen(slave, "r") as stream:
        tele = keyboard(step_m=0.01, stream=stream)
        tele.start()
        try:
            assert tele.read(state()).target_pose[0] == 0.0  # nothing typed: returns at once
            os.write(master, b"wwc")
            cmd = tele.read(state())
            np.testing.assert_allclose(cmd.target_pose[:3], [0.02, 0.0, 0.2])
            assert cmd.gripper_pwm == 2000.0
            os.write(master, b"v")
            assert tele.read(state()).events == {TeleopEvent.SAVE}
        finally:
            tele.stop()
    os.close(master)
