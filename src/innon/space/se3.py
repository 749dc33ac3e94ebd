"""SE(3) as (..., 4, 4) homogeneous matrices, for numpy arrays and torch tensors alike."""

from __future__ import annotations

import numpy as np

from . import _backend as B


def make_pose(R, p):
    """(..., 3, 3), (..., 3) -> (..., 4, 4)."""
    batch = R.shape[:-2]
    T = B.eye_like(R, 4, batch)
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    return T


def pose_from_parts(R, p):
    """Differentiable (torch) or plain construction without in-place writes."""
    top = B.cat([R, p[..., None]], axis=-1)  # (..., 3, 4)
    bottom = B.zeros(R, (*R.shape[:-2], 1, 4))
    bottom[..., 0, 3] = 1.0
    return B.cat([top, bottom], axis=-2)


def inverse(T):
    R = T[..., :3, :3]
    p = T[..., :3, 3]
    Rt = B.swap_last(R)
    return pose_from_parts(Rt, -(Rt @ p[..., None])[..., 0])


def compose(*Ts):
    out = Ts[0]
    for T in Ts[1:]:
        out = out @ T
    return out


def relative(T_a, T_b):
    """Pose of b in a's frame: inv(T_a) @ T_b."""
    return inverse(T_a) @ T_b


def transform_points(T, p):
    """Apply (..., 4, 4) to points (..., N, 3)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    return (p @ B.swap_last(R)) + t[..., None, :]


def inverse_transform_points(T, p):
    """Express world points (..., N, 3) in the frame T (..., 4, 4)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    return (p - t[..., None, :]) @ R


def translation_error(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    return np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1)
