"""Minimal numpy/torch dispatch so that one implementation serves both.

torch is never imported here: command discovery (`innon --help`) imports the space and must stay
fast, and torch costs about a second. A tensor can only exist once torch has been imported, so the
dispatch looks torch up in ``sys.modules``; the torch branches run only after ``is_torch`` said yes.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np


def _torch():
    return sys.modules["torch"]


def is_torch(x: Any) -> bool:
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def cat(xs, axis=-1):
    return _torch().cat(xs, dim=axis) if is_torch(xs[0]) else np.concatenate(xs, axis=axis)


def stack(xs, axis=-1):
    return _torch().stack(xs, dim=axis) if is_torch(xs[0]) else np.stack(xs, axis=axis)


def cross(a, b):
    return _torch().linalg.cross(a, b, dim=-1) if is_torch(a) else np.cross(a, b)


def norm(x, keepdims=True):
    if is_torch(x):
        return _torch().linalg.norm(x, dim=-1, keepdim=keepdims)
    return np.linalg.norm(x, axis=-1, keepdims=keepdims)


def swap_last(x):
    return x.transpose(-1, -2) if is_torch(x) else np.swapaxes(x, -1, -2)


def eye_like(x, n: int, batch_shape):
    if is_torch(x):
        return _torch().eye(n, dtype=x.dtype, device=x.device).expand(*batch_shape, n, n).clone()
    return np.broadcast_to(np.eye(n, dtype=x.dtype), (*batch_shape, n, n)).copy()


def zeros(x, shape):
    if is_torch(x):
        return _torch().zeros(shape, dtype=x.dtype, device=x.device)
    return np.zeros(shape, dtype=x.dtype)


def where(cond, a, b):
    return _torch().where(cond, a, b) if is_torch(a) else np.where(cond, a, b)


def isfinite(x):
    return _torch().isfinite(x) if is_torch(x) else np.isfinite(x)


def repeat(x, n: int, axis=-1):
    return _torch().repeat_interleave(x, n, dim=axis) if is_torch(x) else np.repeat(x, n, axis=axis)


def asarray_like(value, like):
    if is_torch(like):
        return _torch().as_tensor(value, dtype=like.dtype, device=like.device)
    return np.asarray(value, dtype=like.dtype)
