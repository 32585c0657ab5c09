"""LinearNormalizer fitting and checkpoint round trip; rotation-vector <-> 6-D conversions."""
from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from torch import nn

from diffusion_framework.common.rotation import (
    matrix_to_rotvec,
    quat_to_rotvec,
    rot6d_to_rotvec,
    rotvec_to_matrix,
    rotvec_to_rot6d,
)
from diffusion_framework.data import EpisodeDataset, ReplayBuffer
from diffusion_framework.data.normalizer import LinearNormalizer
from helpers_data import SHAPE_META, episode_meta, make_episode


# ---------------------------------------------------------------------------- normalizer
def test_limits_and_gaussian_modes(rng):
    x = rng.normal(3.0, 2.0, size=(500, 4)).astype(np.float32)
    x[:, 3] = 5.0  # a constant dimension
    norm = LinearNormalizer().fit({"a": x, "g": x}, mode={"a": "limits", "g": "gaussian"})
    a = norm["a"].normalize(x)
    np.testing.assert_allclose(a[:, :3].min(0), -1, atol=1e-6)
    np.testing.assert_allclose(a[:, :3].max(0), 1, atol=1e-6)
    np.testing.assert_allclose(a[:, 3], 0.0, atol=1e-6)
    g = norm.normalize({"g": torch.from_numpy(x)})["g"]
    assert isinstance(g, torch.Tensor)
    torch.testing.assert_close(g[:, :3].mean(0), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(g[:, :3].std(0, unbiased=False), torch.ones(3), atol=1e-5, rtol=0)
    back = norm.unnormalize(norm.normalize({"a": x, "g": x}))
    np.testing.assert_allclose(back["a"], x, atol=1e-5)
    np.testing.assert_allclose(back["g"], x, atol=1e-5)


def test_normalizer_errors(rng):
    norm = LinearNormalizer().fit({"action": rng.normal(size=(10, 7))})
    with pytest.raises(KeyError, match="no key 'state'"):
        norm.normalize({"state": np.zeros((2, 7))})
    with pytest.raises(ValueError, match=r"expects \(\.\.\., 7\)"):
        norm["action"].normalize(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="NaN"):
        LinearNormalizer().fit({"x": np.array([[np.nan, 1.0]])})
    with pytest.raises(ValueError, match="mode"):
        LinearNormalizer().fit({"x": np.ones((3, 2))}, mode="minmax")


class TinyPolicy(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.normalizer = LinearNormalizer()
        self.head = nn.Linear(7, 7)


def test_normalizer_survives_a_checkpoint_round_trip(rng):
    policy = TinyPolicy()
    data = {"action": rng.normal(size=(100, 7)), "state": rng.uniform(-2, 5, size=(100, 7))}
    policy.normalizer.fit(data, mode={"action": "limits", "state": "gaussian"})
    buf = io.BytesIO()
    torch.save(policy.state_dict(), buf)
    buf.seek(0)
    restored = TinyPolicy()                       # fresh, unfitted
    restored.load_state_dict(torch.load(buf, weights_only=True))
    x = torch.from_numpy(rng.normal(size=(3, 7)).astype(np.float32))
    for key in data:
        torch.testing.assert_close(restored.normalizer[key].normalize(x), policy.normalizer[key].normalize(x))
    assert sorted(restored.normalizer.keys()) == ["action", "state"]
    assert "normalizer.params.action.scale" in policy.state_dict()


def test_fitted_on_training_episodes_only(tmp_path, rng):
    path = tmp_path / "b.zarr"
    with ReplayBuffer.create(path) as rb:
        for i in range(6):
            ep = make_episode(rng, 8)
            ep["action"] += 100.0 * i  # every episode has its own range
            rb.add_episode(ep, episode_meta())
    ds = EpisodeDataset(path, SHAPE_META, horizon=4, n_obs_steps=2, n_action_steps=2, val_ratio=0.34, seed=0)
    norm = LinearNormalizer().fit({"action": ds.get_all_actions(), "state": ds.get_all_states()})
    train_eps = [e for _, e in ds.episodes]
    assert len(train_eps) == 4
    expected_max = np.max([ReplayBuffer.open(path).get_episode(e)["action"].max(0) for e in train_eps], axis=0)
    np.testing.assert_allclose(norm["action"].stats()["max"], expected_max, rtol=1e-6)


# ---------------------------------------------------------------------------- rotation
def random_rotvecs(rng, n):
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * rng.uniform(0, np.pi, size=(n, 1))


EDGE_ANGLES = [0.0, 1e-12, 1e-7, 1e-4, 0.5, np.pi / 2, np.pi - 1e-3, np.pi - 1e-6]


def test_rotvec_round_trip_numpy_float64(rng):
    axes = rng.normal(size=(len(EDGE_ANGLES), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    r = np.concatenate([random_rotvecs(rng, 1000), axes * np.array(EDGE_ANGLES)[:, None], np.zeros((1, 3))])
    d6 = rotvec_to_rot6d(r)
    assert d6.shape == (len(r), 6) and d6.dtype == np.float64
    np.testing.assert_allclose(rot6d_to_rotvec(d6), r, atol=1e-9, rtol=0)


def test_exactly_pi_gives_the_same_rotation(rng):
    r = np.array([[np.pi, 0, 0], [0, -np.pi, 0], [np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0]])
    back = rot6d_to_rotvec(rotvec_to_rot6d(r))
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), np.pi, atol=1e-9)
    np.testing.assert_allclose(rotvec_to_matrix(back), rotvec_to_matrix(r), atol=1e-9)


def test_rot6d_is_the_first_two_matrix_columns(rng):
    r = random_rotvecs(rng, 20)
    m = rotvec_to_matrix(r)
    np.testing.assert_allclose(np.einsum("nij,nik->njk", m, m), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    np.testing.assert_allclose(rotvec_to_rot6d(r), np.concatenate([m[:, :, 0], m[:, :, 1]], axis=1))
    # a rotation about z by 90 degrees sends x to y
    np.testing.assert_allclose(rotvec_to_rot6d(np.array([0, 0, np.pi / 2])), [0, 1, 0, -1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(matrix_to_rotvec(m), r, atol=1e-9)


def test_torch_keeps_dtype_device_and_batch_shape(rng):
    r = torch.from_numpy(random_rotvecs(rng, 24).reshape(2, 3, 4, 3)).float()
    d6 = rotvec_to_rot6d(r)
    assert isinstance(d6, torch.Tensor) and d6.dtype == torch.float32 and d6.shape == (2, 3, 4, 6)
    torch.testing.assert_close(rot6d_to_rotvec(d6), r, atol=2e-5, rtol=0)
    np.testing.assert_allclose(d6.numpy(), rotvec_to_rot6d(r.numpy()), atol=1e-6)
    assert rotvec_to_rot6d(r.numpy()).dtype == np.float32


def test_unnormalised_6d_still_decodes():
    """Network outputs are not orthonormal: Gram-Schmidt first, so scaled columns decode the same."""
    r = np.array([0.3, -0.2, 0.9])
    d6 = rotvec_to_rot6d(r)
    noisy = np.concatenate([2.5 * d6[:3], 0.7 * d6[3:] + 0.3 * d6[:3]])
    np.testing.assert_allclose(rot6d_to_rotvec(noisy), r, atol=1e-12)


def test_shape_errors_name_the_representation():
    with pytest.raises(ValueError, match=r"rotvec must have shape \(\.\.\., 3\)"):
        rotvec_to_rot6d(np.zeros((2, 7)))
    with pytest.raises(ValueError, match=r"rot6d must have shape"):
        rot6d_to_rotvec(torch.zeros(5))


def test_one_rotation_on_the_numpy_path_agrees_with_the_batched_torch_path(rng):
    """The control loop converts one rotation at a time without torch; both paths give one rotation."""
    angles = np.r_[rng.uniform(0, np.pi, 200), 1e-9, 1e-5, np.pi - 1e-3, np.pi - 1e-6]
    axes = rng.normal(size=(len(angles), 3))
    rotvecs = axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None]
    batched = rotvec_to_matrix(torch.from_numpy(rotvecs)).numpy()
    one_by_one = np.stack([rotvec_to_matrix(r) for r in rotvecs])
    np.testing.assert_allclose(one_by_one, batched, atol=1e-12)
    back = np.stack([matrix_to_rotvec(m) for m in one_by_one])
    np.testing.assert_allclose(back, matrix_to_rotvec(torch.from_numpy(one_by_one)).numpy(), atol=1e-9)
    np.testing.assert_allclose(back, rotvecs, atol=1e-9)
    quats = np.c_[np.cos(angles / 2), np.sin(angles / 2)[:, None] * axes / np.linalg.norm(axes, axis=1, keepdims=True)]
    np.testing.assert_allclose(np.stack([quat_to_rotvec(q) for q in quats]),
                               quat_to_rotvec(torch.from_numpy(quats)).numpy(), atol=1e-9)
