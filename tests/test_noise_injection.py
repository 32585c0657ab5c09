"""Noise injection (DART) while collecting: the arm is pushed off the expert's path, the recorded
actions stay the expert's, and grasps are executed clean."""
import numpy as np
import pytest

from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.collection import run_collect
from diffusion_framework.env.safety import SafetyLimits
from diffusion_framework.env.teleop.scripted import InjectedNoise
from helpers_env import compose_collect, make_fake_env, ramp, run_chunk


def collect_two(tmp_path, name, *extra):
    cfg = compose_collect([f"dataset_path={tmp_path / name}", "operator=alice", "progress=false",
                           "env.render=false", "n_episodes=2", *extra])
    summary = run_collect(cfg)
    assert summary.saved == 2 and summary.discarded_failed == 0
    with ReplayBuffer.open(cfg.dataset_path) as rb:
        return [rb.get_episode(i, keys=["action", "robot_eef_pose"]) for i in range(2)]


def test_the_arm_wanders_off_the_expert_path_but_the_recorded_actions_are_the_experts(tmp_path):
    clean = collect_two(tmp_path, "clean.zarr")
    noisy = collect_two(tmp_path, "noisy.zarr", "teleop.noise_std_m=0.02")
    for c, n in zip(clean, noisy):
        # the expert plans from the object poses, not from where the arm is: same labels, tick for tick
        assert n["action"].shape == c["action"].shape
        np.testing.assert_allclose(n["action"], c["action"], atol=1e-5)
        arm_gap = np.linalg.norm(n["robot_eef_pose"][:, :3] - c["robot_eef_pose"][:, :3], axis=1)
        assert arm_gap.max() > 0.015  # ... while the executed path wandered centimetres off it
        # the gripper closes with the arm back on the clean path (the grasp is executed clean)
        pwm = n["action"][:, 6]
        first_close = int(np.argmax(pwm != pwm[0]))
        assert first_close > 0 and arm_gap[first_close] < 0.002


def test_injected_noise_is_smooth_has_its_scale_and_follows_the_experts_scale():
    noise = InjectedNoise(std_m=0.02, time_s=0.8, control_period=0.1, rng=np.random.default_rng(0))
    offsets = np.array([noise(1.0) for _ in range(20_000)])
    std = offsets.std(axis=0)
    assert np.all((std > 0.012) & (std < 0.022)), std  # about std_m per axis (smoothing takes a little)
    steps = np.diff(offsets, axis=0)
    assert np.sqrt((steps**2).mean()) < 0.35 * std.mean()  # a smooth drift, not a per-tick jitter
    np.testing.assert_allclose(noise(0.5), 0.5 * noise.offset)  # the expert's scale applies ...
    assert not noise(0.0).any()  # ... down to none at all while the fingers act
    assert InjectedNoise(0.0, 0.8, 0.1, np.random.default_rng(0))(1.0) is None
    with pytest.raises(ValueError, match="noise_time_s"):
        InjectedNoise(0.02, 0.0, 0.1, np.random.default_rng(0))


def test_perturbations_move_the_executed_target_only_and_stay_within_the_safety_limits():
    rb = ReplayBuffer.in_memory()
    env, arm, _ = make_fake_env(replay_buffer=rb, safety=SafetyLimits(max_translation_per_step=0.03))
    env.reset(case=0)
    env.start_episode({"operator": "alice"})
    acts, stamps = ramp(env, 3)
    offsets = np.array([[0.0, 0.01, 0.0], [0.0, 0.02, 0.0], [0.0, 0.2, 0.0]])
    run_chunk(env, acts, stamps, perturbations=offsets)
    sent = np.array([c[0][:3] for c in arm.commands])
    np.testing.assert_allclose(sent[:2], acts[:2, :3] + offsets[:2], atol=1e-9)
    assert np.linalg.norm(sent[2] - sent[1]) == pytest.approx(0.03)  # the speed limit holds for what is sent
    env.end_episode(save=True, success=True)
    np.testing.assert_allclose(rb.get_episode(0)["action"], acts, rtol=1e-6)  # ... the labels are as given
    with pytest.raises(ValueError, match=r"perturbations must be finite with shape \(3, 3\)"):
        run_chunk(env, acts, stamps, perturbations=offsets[:2])
