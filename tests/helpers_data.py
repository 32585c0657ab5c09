"""Shared test helpers for the data layer: synthetic episodes that follow the buffer contract."""
from __future__ import annotations

import numpy as np

IMAGE_SIZE = (12, 16)
SHAPE_META = {
    "obs": {
        "camera_0": {"type": "rgb"},
        "camera_1": {"type": "rgb"},
        "state": {"type": "low_dim", "keys": ["robot_eef_pose", "robot_gripper_pwm"], "shape": [7]},
    },
    "action": {"shape": [7]},
}


def episode_meta(**overrides) -> dict:
    meta = dict(operator="alice", task="pick_place", case=0, camera_setup="default",
                start_time=1_700_000_000.0, fps=10.0, success=True)
    meta.update(overrides)
    return meta


def make_episode(rng: np.random.Generator, length: int, image_size: tuple[int, int] = IMAGE_SIZE,
                 t0: float = 0.0) -> dict[str, np.ndarray]:
    """One episode with every contract key; random content so bit-for-bit checks mean something."""
    h, w = image_size
    return {
        "timestamp": t0 + 0.1 * np.arange(length, dtype=np.float64),
        "robot_eef_pose": rng.normal(size=(length, 6)).astype(np.float32),
        "robot_gripper_pwm": rng.uniform(0, 255, size=(length, 1)).astype(np.float32),
        "action": rng.normal(size=(length, 7)).astype(np.float32),
        "camera_0": rng.integers(0, 256, size=(length, h, w, 3), dtype=np.uint8),
        "camera_1": rng.integers(0, 256, size=(length, h, w, 3), dtype=np.uint8),
    }


def assert_episode_equal(got: dict[str, np.ndarray], expected: dict[str, np.ndarray]) -> None:
    assert sorted(got) == sorted(expected)
    for key, value in expected.items():
        assert got[key].dtype == value.dtype, key
        np.testing.assert_array_equal(got[key], value, err_msg=key)
