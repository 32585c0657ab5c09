"""Small numpy helpers for poses given as x y z + rotation vector (no SciPy dependency)."""
from __future__ import annotations

import numpy as np


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def rotvec_to_matrix(rotvec) -> np.ndarray:
    """Rodrigues' formula."""
    r = np.asarray(rotvec, float)
    angle = np.linalg.norm(r)
    if angle < 1e-12:
        return np.eye(3) + _skew(r)
    k = _skew(r / angle)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def matrix_to_rotvec(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, float)
    cos = np.clip((np.trace(m) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-7:
        return np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / 2
    if np.pi - angle < 1e-4:  # near pi: axis from the symmetric part
        axis = np.sqrt(np.clip((np.diag(m) + 1) / 2, 0, None))
        i = int(np.argmax(axis))
        axis = m[:, i] + m[i, :]
        axis[i] = 2 * (m[i, i] + 1)
        antisym = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
        if np.dot(axis, antisym) < 0:  # the sign the (tiny) antisymmetric part still carries
            axis = -axis
        return axis / np.linalg.norm(axis) * angle
    axis = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / (2 * np.sin(angle))
    return axis * angle


def limit_rotation_step(reference_rotvec, target_rotvec, max_angle: float) -> np.ndarray:
    """The rotation at most `max_angle` radians from `reference` along the way to `target`."""
    r_ref = rotvec_to_matrix(reference_rotvec)
    delta = matrix_to_rotvec(rotvec_to_matrix(target_rotvec) @ r_ref.T)
    angle = np.linalg.norm(delta)
    if angle <= max_angle:
        return np.asarray(target_rotvec, float)
    return matrix_to_rotvec(rotvec_to_matrix(delta * (max_angle / angle)) @ r_ref)


def rotation_distance(a, b) -> float:
    """Angle in radians between two rotations given as rotation vectors."""
    return float(np.linalg.norm(matrix_to_rotvec(rotvec_to_matrix(a) @ rotvec_to_matrix(b).T)))
