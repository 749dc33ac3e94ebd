"""Resampling time series of poses and vectors onto a new clock (30 Hz by default).

Rotations are interpolated on SO(3) (geodesic, i.e. slerp), positions and vectors linearly;
a resampled sample is valid only where both neighbours are valid. Batched over any trailing
shape: poses (T, ..., 4, 4), vectors (T, ...).
"""

from __future__ import annotations

import numpy as np

from .errors import SpaceError
from .rotations import so3_exp, so3_log

CONTROL_RATE_HZ = 30.0


def uniform_times(t_start: float, t_stop: float, rate: float = CONTROL_RATE_HZ) -> np.ndarray:
    """t_start, t_start + 1/rate, ... up to t_stop (inclusive within 1e-9 s)."""
    n = int(np.floor((t_stop - t_start) * rate + 1e-9)) + 1
    return t_start + np.arange(n) / rate


def _bracket(times: np.ndarray, new_times: np.ndarray, field: str):
    times = np.asarray(times, dtype=np.float64)
    new_times = np.asarray(new_times, dtype=np.float64)
    if times.ndim != 1 or len(times) < 2:
        raise SpaceError(field, f"need at least 2 timestamps to resample, got shape {times.shape}")
    if not np.all(np.diff(times) > 0):
        i = int(np.argmax(~(np.diff(times) > 0)))
        raise SpaceError(
            field, f"timestamps must increase strictly (index {i}: {times[i]} -> {times[i + 1]})"
        )
    if new_times.min() < times[0] - 1e-9 or new_times.max() > times[-1] + 1e-9:
        raise SpaceError(
            field,
            f"requested times [{new_times.min():.4f}, {new_times.max():.4f}] outside the samples "
            f"[{times[0]:.4f}, {times[-1]:.4f}]",
        )
    i = np.clip(np.searchsorted(times, new_times, side="right") - 1, 0, len(times) - 2)
    u = np.clip((new_times - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
    return i, u


def resample_vectors(times, x, new_times, field: str = "vector") -> np.ndarray:
    """Linear interpolation of x (T, ...) at new_times; exact at the samples."""
    i, u = _bracket(times, new_times, field)
    x = np.asarray(x)
    u = u.reshape((-1,) + (1,) * (x.ndim - 1))
    a, b = x[i], x[i + 1]
    out = a + u * (b - a)
    return np.where(u >= 1.0, b, np.where(u <= 0.0, a, out))


def resample_poses(times, poses, new_times, field: str = "pose") -> np.ndarray:
    """Interpolate poses (T, ..., 4, 4): geodesic in rotation, linear in translation."""
    i, u = _bracket(times, new_times, field)
    poses = np.asarray(poses, dtype=np.float64)
    Ra, Rb = poses[i, ..., :3, :3], poses[i + 1, ..., :3, :3]
    ub = u.reshape((-1,) + (1,) * (poses.ndim - 3))
    w = so3_log(np.swapaxes(Ra, -1, -2) @ Rb) * ub[..., None]
    R = Ra @ so3_exp(w)
    p = poses[i, ..., :3, 3] + ub[..., None] * (poses[i + 1, ..., :3, 3] - poses[i, ..., :3, 3])
    out = np.zeros(R.shape[:-2] + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    # exact at the samples themselves
    ub4 = ub[..., None, None]
    return np.where(ub4 >= 1.0, poses[i + 1], np.where(ub4 <= 0.0, poses[i], out))


def resample_mask(times, valid, new_times, field: str = "mask") -> np.ndarray:
    """Valid where every neighbour that contributes weight is valid."""
    i, u = _bracket(times, new_times, field)
    valid = np.asarray(valid, dtype=bool)
    ub = u.reshape((-1,) + (1,) * (valid.ndim - 1))
    return (valid[i] | (ub >= 1.0)) & (valid[i + 1] | (ub <= 0.0))


def nearest_indices(times, query_times, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest sample for each query time, and whether it lies within tolerance.

    Used to synchronise streams (e.g. images as the reference clock, nearest proprio sample).
    """
    times = np.asarray(times, dtype=np.float64)
    q = np.asarray(query_times, dtype=np.float64)
    j = np.clip(np.searchsorted(times, q), 1, len(times) - 1)
    left_closer = np.abs(q - times[j - 1]) <= np.abs(times[j] - q)
    idx = np.where(left_closer, j - 1, j)
    if len(times) == 1:
        idx = np.zeros_like(idx)
    return idx, np.abs(times[idx] - q) <= tolerance
