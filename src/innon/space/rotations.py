"""Rotation representations: 6D (first two columns), axis-angle, quaternions. Batched.

`matrix_to_rot6d` / `rot6d_to_matrix` accept numpy arrays or torch tensors (the torch path
is differentiable); the rest is numpy, for data processing.
"""

from __future__ import annotations

import numpy as np

from . import _backend as B
from .errors import SpaceError

ORTHONORMAL_TOL = 1e-4


def matrix_to_rot6d(R):
    """(..., 3, 3) -> (..., 6) = [R00, R10, R20, R01, R11, R21] (the first two columns)."""
    return B.cat([R[..., :, 0], R[..., :, 1]], axis=-1)


def rot6d_to_matrix(d6, eps: float = 1e-8):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two stored columns."""
    a1, a2 = d6[..., 0:3], d6[..., 3:6]
    b1 = a1 / (B.norm(a1) + eps) if B.is_torch(d6) else a1 / np.maximum(B.norm(a1), eps)
    proj = (b1 * a2).sum(-1, keepdims=True) if not B.is_torch(d6) else (b1 * a2).sum(-1, keepdim=True)
    b2 = a2 - proj * b1
    b2 = b2 / (B.norm(b2) + eps) if B.is_torch(d6) else b2 / np.maximum(B.norm(b2), eps)
    b3 = B.cross(b1, b2)
    return B.stack([b1, b2, b3], axis=-1)


def rot6d_rows_to_matrix(d6):
    """Decode the HAT/PH2D convention (the first two ROWS of R stored)."""
    return B.swap_last(rot6d_to_matrix(d6))


def matrix_to_rot6d_rows(R):
    return matrix_to_rot6d(B.swap_last(R))


def orthonormality_error(R: np.ndarray) -> np.ndarray:
    """max |R^T R - I| per matrix, +inf where the determinant is not positive."""
    RtR = np.swapaxes(R, -1, -2) @ R
    err = np.abs(RtR - np.eye(3)).max(axis=(-1, -2))
    return np.where(np.linalg.det(R) > 0, err, np.inf)


def check_rotation(R, field: str, valid=None, tol: float = ORTHONORMAL_TOL, where: str = "") -> None:
    """Raise SpaceError naming ``field`` if any (valid) matrix is not a proper rotation."""
    Rn = R.detach().cpu().numpy() if B.is_torch(R) else np.asarray(R)
    err = orthonormality_error(Rn.astype(np.float64))
    if valid is not None:
        v = valid.detach().cpu().numpy() if B.is_torch(valid) else np.asarray(valid)
        err = np.where(v, err, 0.0)
    if np.any(~(err <= tol)):
        bad = np.argwhere(~(err <= tol))[0]
        raise SpaceError(
            field,
            f"not a proper rotation at index {tuple(int(i) for i in bad)} "
            f"(max |R^T R - I| = {float(err[tuple(bad)]):.3g}, tolerance {tol})",
            where,
        )


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of each rotation, accurate near 0 and pi."""
    vee = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1
    )
    s = np.linalg.norm(vee, axis=-1) / 2
    c = (np.trace(R, axis1=-2, axis2=-1) - 1) / 2
    return np.arctan2(s, c)


def relative_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    return rotation_angle(np.swapaxes(Ra, -1, -2) @ Rb)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) unit quaternions (w, x, y, z), w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack(
        [
            np.stack(
                [
                    1 + tr,
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    1 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4)
    choice = np.argmax(np.stack([tr, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cand, choice[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def so3_log(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) axis-angle, robust over the whole range [0, pi]."""
    q = matrix_to_quat(R)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, q[..., :1])
    # small angles: angle/s -> 2/w
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-300), 2.0 / np.maximum(q[..., :1], 1e-12))
    return v * scale


def so3_exp(w: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 3, 3) by Rodrigues' formula."""
    w = np.asarray(w, dtype=np.float64)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    small = th < 1e-8
    th_safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6, np.sin(th_safe) / th_safe)
    b = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(th_safe)) / th_safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def yaw_rotation(yaw) -> np.ndarray:
    """Rotation(s) about +z by ``yaw`` radians."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotations (n, 3, 3)."""
    q = rng.normal(size=(n, 4))
    return quat_to_matrix(q)
