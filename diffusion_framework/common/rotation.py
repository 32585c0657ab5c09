"""All rotation math: rotation vectors, matrices, quaternions and continuous 6-D rotations.

A rotation vector is axis * angle (radians); a quaternion is (w, x, y, z); the 6-D form
(Zhou et al., 2019) is the first two columns of the rotation matrix, continuous where a
rotation vector jumps (angle pi) and so easier to regress. The conversions accept numpy
arrays or torch tensors of any leading shape and return the same kind. numpy inputs are
computed in float64 and returned in their own dtype; torch inputs stay in their dtype and
device.

One rotation (a numpy (3,) vector, (3, 3) matrix or (4,) quaternion), as the control loop converts
at every tick, takes a float64 numpy path: Rodrigues' formula and its inverse, MuJoCo's quaternion
routines. It gives the same rotations as the batched torch path (to 1e-10) at a tenth of the
cost per call.

rot6d -> rotvec goes through Gram-Schmidt (any 6-D vector maps to a valid rotation) and a
quaternion (Shepperd's method), which stays accurate near 0 and near pi. The rotation
vector returned has angle in [0, pi]; a vector with angle <= pi comes back unchanged
(at exactly pi, r and -r are the same rotation and either may come back).
"""
from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

Array = TypeVar("Array", np.ndarray, torch.Tensor)
_SMALL = 1e-4  # below this angle (rad) Taylor series replace sin(x)/x and friends


def _as_torch(x: Array) -> tuple[torch.Tensor, bool, np.dtype | None]:
    if isinstance(x, torch.Tensor):
        return x, False, None
    arr = np.asarray(x)
    dtype = arr.dtype if np.issubdtype(arr.dtype, np.floating) else np.dtype(np.float64)
    return torch.from_numpy(arr.astype(np.float64)), True, dtype


def _back(t: torch.Tensor, was_numpy: bool, dtype: np.dtype | None) -> Array:
    return t.numpy().astype(dtype) if was_numpy else t


def _check_last(t: torch.Tensor, n: int, name: str) -> None:
    if t.shape[-1:] != (n,):
        raise ValueError(f"{name} must have shape (..., {n}), got {tuple(t.shape)}")


def _rotvec_to_matrix(r: torch.Tensor) -> torch.Tensor:
    theta2 = (r * r).sum(-1, keepdim=True)
    theta = theta2.sqrt()
    small = theta < _SMALL
    safe = torch.where(small, torch.ones_like(theta), theta)
    a = torch.where(small, 1 - theta2 / 6, torch.sin(safe) / safe)                 # sin(t)/t
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(safe)) / (safe * safe))  # (1-cos t)/t^2
    x, y, z = r.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*r.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand_as(k)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


def _matrix_to_quaternion(m: torch.Tensor) -> torch.Tensor:
    """(w, x, y, z) with w >= 0, by the numerically largest of the four candidates."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4*q_i^2 for i = w, x, y, z
    sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    d = lambda i, j: m[..., i, j]  # noqa: E731
    candidates = torch.stack([
        torch.stack([sq[..., 0], d(2, 1) - d(1, 2), d(0, 2) - d(2, 0), d(1, 0) - d(0, 1)], -1),
        torch.stack([d(2, 1) - d(1, 2), sq[..., 1], d(1, 0) + d(0, 1), d(0, 2) + d(2, 0)], -1),
        torch.stack([d(0, 2) - d(2, 0), d(1, 0) + d(0, 1), sq[..., 2], d(2, 1) + d(1, 2)], -1),
        torch.stack([d(1, 0) - d(0, 1), d(0, 2) + d(2, 0), d(2, 1) + d(1, 2), sq[..., 3]], -1),
    ], -2)  # row i = 4*q_i * q
    best = sq.argmax(-1)
    return _unit_w_positive(torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2))


def _unit_w_positive(q: torch.Tensor) -> torch.Tensor:
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def _quaternion_to_rotvec(q: torch.Tensor) -> torch.Tensor:
    w, v = q[..., :1], q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)          # sin(theta/2)
    theta = 2 * torch.atan2(s, w)
    small = theta < _SMALL
    safe = torch.where(small, torch.ones_like(s), s)
    factor = torch.where(small, 2 + theta * theta / 12, theta / safe)  # theta / sin(theta/2)
    return v * factor


def _gram_schmidt(d6: torch.Tensor) -> torch.Tensor:
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = b2 / b2.norm(dim=-1, keepdim=True)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], -1)      # columns


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _one_rotvec_to_matrix(r: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(r)
    if angle < 1e-12:
        return np.eye(3) + _skew(r)
    k = _skew(r / angle)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def _one_matrix_to_rotvec(m: np.ndarray) -> np.ndarray:
    antisym = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    angle = np.arccos(np.clip((np.trace(m) - 1) / 2, -1.0, 1.0))
    if angle < 1e-7:
        return antisym / 2
    if np.pi - angle < 1e-4:  # near pi: the axis from the symmetric part, signed by what antisym still carries
        i = int(np.argmax(np.diag(m)))
        axis = m[:, i] + m[i, :]
        axis[i] = 2 * (m[i, i] + 1)
        axis = -axis if np.dot(axis, antisym) < 0 else axis
        return axis / np.linalg.norm(axis) * angle
    return antisym / (2 * np.sin(angle)) * angle


def _single(x, ndim: int) -> bool:
    return not isinstance(x, torch.Tensor) and np.ndim(x) == ndim


def rotvec_to_matrix(rotvec: Array) -> Array:
    """(..., 3) rotation vectors -> (..., 3, 3) rotation matrices."""
    if _single(rotvec, 1) and np.shape(rotvec) == (3,):
        return _one_rotvec_to_matrix(np.asarray(rotvec, float))
    t, was_np, dtype = _as_torch(rotvec)
    _check_last(t, 3, "rotvec")
    return _back(_rotvec_to_matrix(t), was_np, dtype)


def matrix_to_rotvec(matrix: Array) -> Array:
    """(..., 3, 3) rotation matrices -> (..., 3) rotation vectors with angle in [0, pi]."""
    if _single(matrix, 2) and np.shape(matrix) == (3, 3):
        return _one_matrix_to_rotvec(np.asarray(matrix, float))
    t, was_np, dtype = _as_torch(matrix)
    if t.shape[-2:] != (3, 3):
        raise ValueError(f"matrix must have shape (..., 3, 3), got {tuple(t.shape)}")
    return _back(_quaternion_to_rotvec(_matrix_to_quaternion(t)), was_np, dtype)


def rotvec_to_rot6d(rotvec: Array) -> Array:
    """(..., 3) -> (..., 6): first column then second column of the rotation matrix."""
    t, was_np, dtype = _as_torch(rotvec)
    _check_last(t, 3, "rotvec")
    m = _rotvec_to_matrix(t)
    return _back(torch.cat([m[..., :, 0], m[..., :, 1]], -1), was_np, dtype)


def rot6d_to_rotvec(rot6d: Array) -> Array:
    """(..., 6) -> (..., 3), orthonormalising first (any non-degenerate 6-D vector is valid)."""
    t, was_np, dtype = _as_torch(rot6d)
    _check_last(t, 6, "rot6d")
    return _back(_quaternion_to_rotvec(_matrix_to_quaternion(_gram_schmidt(t))), was_np, dtype)


def quat_to_rotvec(quat: Array) -> Array:
    """(..., 4) quaternions (w x y z, any norm or sign) -> (..., 3) rotation vectors, angle in [0, pi]."""
    if _single(quat, 1) and np.shape(quat) == (4,):
        import mujoco  # here, not at the top: sim/simulation.py must import triton before mujoco (see there)

        q = np.asarray(quat, float) / np.linalg.norm(quat)
        vel = np.zeros(3)
        mujoco.mju_quat2Vel(vel, -q if q[0] < 0 else q, 1.0)
        return vel
    t, was_np, dtype = _as_torch(quat)
    _check_last(t, 4, "quat")
    return _back(_quaternion_to_rotvec(_unit_w_positive(t)), was_np, dtype)


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """(3,) rotation vector -> unit quaternion (w x y z), by MuJoCo's mju_axisAngle2Quat (the sim's numerics)."""
    import mujoco  # here, not at the top: sim/simulation.py must import triton before mujoco (see there)

    rotvec = np.asarray(rotvec, float)
    angle = float(np.linalg.norm(rotvec))
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    if angle > 1e-12:
        mujoco.mju_axisAngle2Quat(quat, rotvec / angle, angle)
    return quat


def yaw_to_quat(yaw: float) -> np.ndarray:
    """A rotation of `yaw` radians about z as a quaternion (w x y z)."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_to_yaw(quat: np.ndarray) -> float:
    """The z-y-x Euler yaw (radians) of a quaternion (w x y z)."""
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """The unit quaternion a fraction `s` of the way from `q0` to `q1` along the shorter arc."""
    if np.dot(q0, q1) < 0:
        q1 = -q1
    dot = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q)


def limit_rotation_step(reference_rotvec, target_rotvec, max_angle: float) -> np.ndarray:
    """The rotation at most `max_angle` radians from `reference` along the way to `target` (float64)."""
    reference, target = np.asarray(reference_rotvec, float), np.asarray(target_rotvec, float)
    r_ref = rotvec_to_matrix(reference)
    delta = matrix_to_rotvec(rotvec_to_matrix(target) @ r_ref.T)
    angle = np.linalg.norm(delta)
    if angle <= max_angle:
        return target
    return matrix_to_rotvec(rotvec_to_matrix(delta * (max_angle / angle)) @ r_ref)


def rotation_distance(a, b) -> float:
    """Angle in radians between two rotations given as rotation vectors."""
    ma, mb = rotvec_to_matrix(np.asarray(a, float)), rotvec_to_matrix(np.asarray(b, float))
    return float(np.linalg.norm(matrix_to_rotvec(ma @ mb.T)))
