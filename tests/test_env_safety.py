"""Workspace and speed clamps, rotation math, and timestamped action filtering."""
import numpy as np
import pytest

from diffusion_framework.common.rotation import (limit_rotation_step, matrix_to_rotvec, rotation_distance,
                                                 rotvec_to_matrix)
from diffusion_framework.env.action_queue import schedule_actions
from diffusion_framework.env.safety import SafetyLimits, clamp_target

LIMITS = SafetyLimits(workspace_low=(-0.2, -0.2, 0.02), workspace_high=(0.2, 0.2, 0.3),
                      max_translation_per_step=0.05, max_rotation_per_step=0.2)


def test_rotvec_matrix_round_trip_including_near_pi(rng):
    for angle in [0.0, 1e-9, 0.3, 2.0, np.pi - 1e-6, np.pi]:
        axis = rng.normal(size=3)
        r = axis / np.linalg.norm(axis) * angle
        m = rotvec_to_matrix(r)
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(m)), m, atol=1e-5)


def test_workspace_box_clamps_position():
    prev = np.array([0.19, 0.0, 0.05, 0, 0, 0])
    out = clamp_target(np.array([0.25, 0.0, 0.0, 0, 0, 0]), prev, LIMITS)
    assert out[0] == pytest.approx(0.2) and out[2] == pytest.approx(0.02)


def test_speed_limit_per_step_translation_and_rotation():
    prev = np.zeros(6) + [0, 0, 0.1, 0, 0, 0]
    far = np.array([0.1, 0.1, 0.1, 0, 0, 1.0])
    out = clamp_target(far, prev, LIMITS)
    assert np.linalg.norm(out[:3] - prev[:3]) == pytest.approx(0.05)
    np.testing.assert_allclose((out[:3] - prev[:3]) / 0.05, [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-9)
    assert rotation_distance(out[3:], prev[3:]) == pytest.approx(0.2)
    np.testing.assert_allclose(out[3:], [0, 0, 0.2], atol=1e-9)  # along the way to the target
    near = prev + [0.01, 0, 0, 0, 0, 0.1]
    np.testing.assert_allclose(clamp_target(near, prev, LIMITS), near)


def test_rotation_step_limit_about_a_rotated_reference():
    ref = np.array([0.4, -0.3, 1.0])
    target = np.array([-1.0, 0.5, 0.2])
    out = limit_rotation_step(ref, target, 0.1)
    assert rotation_distance(out, ref) == pytest.approx(0.1, abs=1e-6)
    assert rotation_distance(out, target) < rotation_distance(ref, target)


def test_bad_limits_are_named():
    with pytest.raises(ValueError, match="low < high"):
        SafetyLimits(workspace_low=(0, 0, 0), workspace_high=(1, -1, 1))


def test_schedule_drops_stale_beyond_horizon_and_nonfinite():
    a = np.zeros((6, 7))
    a[3, 2] = np.nan
    a[4, 6] = np.inf
    ts = np.array([0.9, 1.0, 1.1, 1.2, 1.3, 3.5])  # now = 1.0, horizon 2 s
    plan = schedule_actions(a, ts, now=1.0, horizon_s=2.0)
    assert plan.counts.as_dict() == {"executed": 0, "dropped_stale": 2, "dropped_horizon": 1,
                                     "rejected_nonfinite": 2, "superseded": 0}
    np.testing.assert_allclose(plan.timestamps, [1.1])


def test_schedule_orders_and_lets_the_later_duplicate_win():
    a = np.arange(21, dtype=float).reshape(3, 7)
    plan = schedule_actions(a, np.array([1.3, 1.2, 1.3]), now=1.0, horizon_s=2.0)
    np.testing.assert_allclose(plan.timestamps, [1.2, 1.3])
    np.testing.assert_allclose(plan.actions[:, 0], [7, 14])
    assert plan.counts.dropped_stale == 1


def test_schedule_accounts_for_action_latency():
    plan = schedule_actions(np.zeros((2, 7)), np.array([1.05, 1.2]), now=1.0, horizon_s=2.0, latency_s=0.1)
    assert plan.counts.dropped_stale == 1 and len(plan.timestamps) == 1


def test_schedule_rejects_wrong_shapes_by_name():
    with pytest.raises(ValueError, match=r"shape \(N, 7\)"):
        schedule_actions(np.zeros((2, 6)), np.zeros(2), 0.0, 1.0)
    with pytest.raises(ValueError, match="timestamps must have shape"):
        schedule_actions(np.zeros((2, 7)), np.zeros(3), 0.0, 1.0)
