"""policy.relative_position: chunks learned as offsets from the arm's current position."""
import numpy as np
import pytest
import torch

from diffusion_framework.policy.parts import make_policy
from test_policy import B, HORIZON, TO, obs_batch, raw_actions
from helpers_train import compose_train, tiny_overrides

OFFSET = 0.02  # the demonstrated chunks never leave the arm by more than this (m)


def relative_policy(extra=()):
    cfg = compose_train([*tiny_overrides(["unused.zarr"], "resnet18", "unet"), "policy.relative_position=true", *extra])
    return make_policy(cfg.policy)


def windows_near_the_arm(n: int, rng: np.random.Generator) -> dict:
    """Training windows whose action positions stay within OFFSET of the last observed position."""
    state = raw_actions(n * TO, rng).reshape(n, TO, 7)
    action = raw_actions(n * HORIZON, rng).reshape(n, HORIZON, 7)
    action[..., :3] = state[:, -1:, :3] + rng.uniform(-OFFSET, OFFSET, (n, HORIZON, 3))
    return {"action": action, "state": state}


def test_relative_chunks_start_where_the_arm_is_wherever_that_is():
    policy = relative_policy()
    policy.fit_normalizer(windows_near_the_arm(300, np.random.default_rng(0)))
    policy.eval()
    obs = obs_batch()
    for shift in [0.0, 0.5, -1.0]:  # far outside the positions seen in training
        moved = {**obs, "state": obs["state"].clone()}
        moved["state"][..., 0] += shift
        pred = policy.predict_action(moved, generator=torch.Generator().manual_seed(0))["action_pred"]
        arm = moved["state"][:, -1:, :3]
        assert pred.shape == (B, HORIZON, 7)
        assert (pred[..., :3] - arm).abs().max() <= OFFSET + 1e-4, shift


def test_relative_loss_targets_the_offsets():
    policy = relative_policy()
    windows = windows_near_the_arm(300, np.random.default_rng(0))
    policy.fit_normalizer(windows)
    # the normaliser saw offsets (|x| <= OFFSET), not absolute positions (0.2..0.6 m)
    stats = policy.normalizer["action"].state_dict()
    assert stats["input_max"][:3].max() <= OFFSET and stats["input_min"][:3].min() >= -OFFSET
    obs = obs_batch()
    action = torch.from_numpy(windows["action"][:B])
    back = policy._actions_from_frame(policy._actions_to_frame(action, obs), obs)
    assert torch.allclose(back, action, atol=1e-6)
    assert torch.isfinite(policy.train().compute_loss({"obs": obs, "action": action}))


def test_relative_position_needs_windows_and_a_pose_observation():
    policy = relative_policy()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="needs windows"):
        policy.fit_normalizer({"action": raw_actions(50, rng), "state": raw_actions(50, rng)})
    with pytest.raises(Exception, match="robot_eef_pose"):
        relative_policy(["task.shape_meta.obs.state.keys=[robot_joint_pos]"])
