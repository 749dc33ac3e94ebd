"""What the retargeting solvers minimise, written once for both of them.

The batched solver (`arms.Arm`, `hands.Hand`: numpy over all frames) and the single-frame one
(`single.SingleFrame`: Pinocchio, one frame) compute kinematics their own way: a wrist pose and its
Jacobian, or the fingertips in the canonical wrist frame and theirs. An objective turns those into
its cost, weighted residuals and Jacobian rows, and takes one step from them, the same in both
(as a pink ``Task`` has its error and Jacobian, and dex-retargeting has one ``Optimizer`` per
formulation):

- `WristPose`: the arm's 6-D task (position in m, rotation in rad x ``rotation_weight`` m/rad), damped
  least squares whose damping grows with the error, a null-space pull toward a reference posture.
- `VectorObjective`: the wrist -> fingertip vectors onto the target's (dex-retargeting's vector
  retargeting), Huber loss minimised by iteratively reweighted least squares, Levenberg-Marquardt steps.
- `DexPilotObjective`: the same plus the thumb -> finger vectors, weighted up when the target pair
  pinches (DexPilot).

A new hand formulation is a subclass of `HandObjective` with its ``evaluate``, added to `OBJECTIVES`
(the ``objective=`` names). Every array may carry leading frame dimensions: (N, ...) in the batched
solver, none in the single-frame one. Steps stay within the joint limits: joints pressed against a
limit leave the step (an active set), a step is capped at ``max_step`` rad per joint and clamped.
"""

from __future__ import annotations

import functools
from typing import ClassVar

import numpy as np

from innon.space import so3_log


def _sumsq(x):
    # of one vector (the single-frame solver): a dot product, one call less per step
    return x @ x if x.ndim == 1 else (x * x).sum(-1)


def norm(x):
    """Euclidean norm over the last axis."""
    return np.sqrt(_sumsq(x))


def huber(d, delta: float):
    """Per-residual IRLS row scale sqrt(w) and the summed Huber loss, for distances d (..., K).

    ``delta`` <= 0: plain least squares (scale 1, loss d^2 / 2)."""
    if delta <= 0:
        return np.ones_like(d), 0.5 * _sumsq(d)
    big = d > delta
    w = np.where(big, delta / np.maximum(d, 1e-300), 1.0)
    loss = np.where(big, delta * (d - 0.5 * delta), 0.5 * d * d).sum(-1)
    return np.sqrt(w), loss


def rot_log(R):
    """Axis-angle of rotations (N, 3, 3): trace/skew formula, the robust one near pi."""
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    c = np.clip((R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1) * 0.5, -1.0, 1.0)
    ang = np.arccos(c)
    s2 = norm(w)  # 2 sin(angle)
    scale = np.where(ang < 1e-6, 0.5 + ang * ang / 12, ang / np.maximum(s2, 1e-300))
    out = w * scale[:, None]
    far = ang > 3.0
    if far.any():
        out[far] = so3_log(R[far])
    return out


def _mv(A, x):
    """A (..., m, n) @ x (..., n) -> (..., m)."""
    return (A @ x[..., None])[..., 0]


def active_set(solve, J, q, lo, hi, passes: int = 2):
    """dq = solve(J); joints pressed against a limit that dq pushes further leave J's columns and the
    step is solved again (``passes`` - 1 times at most): the others then take a full step instead of
    creeping along the clamped direction."""
    at_lo, at_hi = q <= lo + 1e-9, q >= hi - 1e-9
    for p in range(passes):
        dq = solve(J)
        blocked = (at_lo & (dq < 0)) | (at_hi & (dq > 0))
        if p == passes - 1 or not blocked.any():
            break
        J = J * ~blocked[..., None, :]
    return dq


def limited_step(q, dq, max_step: float, lo, hi):
    """q + dq with dq scaled to at most ``max_step`` (rad, max over joints), clamped to the limits."""
    if dq.ndim == 1:  # one frame: scalars (the same numbers, less overhead per step)
        dq = dq * min(1.0, max_step / max(np.abs(dq).max(), 1e-12))
    else:
        m = np.abs(dq).max(-1, keepdims=True)
        dq = dq * np.minimum(1.0, max_step / np.maximum(m, 1e-12))
    return np.minimum(np.maximum(q + dq, lo), hi)


@functools.cache
def _eye(n: int) -> np.ndarray:
    e = np.eye(n)
    e.flags.writeable = False
    return e


class WristPose:
    """An arm's task: its wrist frame onto a target pose.

    Error: position (m) and rotation (axis-angle, rad), weighed ``rotation_weight`` m/rad; cost
    |e_p| + w |e_r|. Step: damped least squares with damping ``damping`` + ``error_damping`` x |e|
    (cautious steps toward far or unreachable targets) and a ``posture_gain`` pull toward a reference
    posture in the Jacobian's null space (regularises without biasing the task).
    """

    def __init__(self, options):
        self.opt = options
        self.rotation_weight = options.rotation_weight

    def error(self, target, pose):
        """target, pose (N, 4, 4) -> position error (N, 3) m, rotation error (N, 3) rad (axis-angle)."""
        ep = target[:, :3, 3] - pose[:, :3, 3]
        er = rot_log(target[:, :3, :3] @ np.swapaxes(pose[:, :3, :3], -1, -2))
        return ep, er

    def cost(self, pe, re):
        """Error norms (m, rad) -> cost (m)."""
        return pe + self.rotation_weight * re

    def converged(self, pe, re):
        return (pe < self.opt.tol_position) & (re < self.opt.tol_rotation)

    def jacobian(self, Jp, Jr, axis: int = -1):
        """Linear and angular Jacobian parts -> the weighted 6-D Jacobian, stacked along ``axis`` (the
        task axis: -1 for (..., n, 3) parts with joints as rows, -2 for (..., 3, n))."""
        return np.concatenate([Jp, self.rotation_weight * Jr], axis)

    def residual(self, ep, er):
        return np.concatenate([ep, self.rotation_weight * er], -1)

    def step(self, J, e, q, ref, lo, hi):
        """One damped least-squares step: J (..., 6, n) weighted, e (..., 6) weighted, q and the
        null-space reference (..., n) -> the next q (..., n), within [lo, hi]."""
        o = self.opt
        lam = o.damping + o.error_damping * norm(e)
        lam = lam[..., None, None] if np.ndim(lam) else lam
        eye6, eyen = _eye(6), _eye(J.shape[-1])

        def solve(J):
            Jt = np.swapaxes(J, -1, -2)
            Jpinv = Jt @ np.linalg.inv(J @ Jt + lam * eye6)  # (..., n, 6)
            N = eyen - Jpinv @ J
            return _mv(Jpinv, e) + o.posture_gain * _mv(N, ref - q)

        return limited_step(q, active_set(solve, J, q, lo, hi), o.max_step, lo, hi)


class HandObjective:
    """A hand's objective over its fingertips in the canonical wrist frame.

    Built for the targets (..., 5, 3) (thumb..little, m) and which are given (..., 5). A posture is
    evaluated in two parts, so that a solver stopping on the cost skips the Jacobian: ``evaluate``
    (its tips (..., 5, 3) -> the cost and the weighted vector residuals) and ``linearise`` (those and
    the tips' Jacobian (..., 5, 3, k) in the hand's independent joints -> least-squares rows);
    ``step`` is Levenberg-Marquardt on those rows with a small pull (``hand_regularization``) toward
    a reference posture. Each residual vector goes through a Huber loss (``huber_delta``; robust to
    targets the hand cannot follow, as dex-retargeting's), minimised by iteratively reweighted least
    squares: rows scaled by sqrt(weight).
    """

    name: ClassVar[str]

    def __init__(self, target, valid, options):
        self.opt = options
        self.target = target
        self.weight = np.asarray(valid).astype(np.float64)

    def evaluate(self, tips, rows=...):
        """-> cost (...,) and the terms for `linearise`, for the frames ``rows`` of the targets (an index
        array; all of them by default)."""
        raise NotImplementedError

    def _term(self, v, target, w, pairs: bool):
        """One group of K residual vectors: v, target (..., K, 3), weights (..., K)."""
        r = (v - target) * w[..., None]
        hw, cost = huber(norm(r), self.opt.huber_delta)
        return cost, (r, hw, w, pairs)

    def linearise(self, terms, Jt):
        """Terms and the tips' Jacobian (..., 5, 3, k) -> residual rows (..., m), Jacobian rows (..., m, k)."""
        res, J = [], []
        for r, hw, w, pairs in terms:
            lead, m = r.shape[:-2], 3 * r.shape[-2]
            Jv = Jt[..., 1:, :, :] - Jt[..., :1, :, :] if pairs else Jt
            res.append((r * hw[..., None]).reshape(*lead, m))
            J.append((Jv * (w * hw)[..., None, None]).reshape(*lead, m, -1))
        if len(terms) == 1:
            return res[0], J[0]
        return np.concatenate(res, -1), np.concatenate(J, -2)

    def step(self, J, r, q, ref, scale, lo, hi):
        """One LM step on rows J (..., m, k), r (..., m) from q (..., k), times ``scale`` (...,)."""
        o = self.opt
        eyek = _eye(J.shape[-1])
        scale = scale[..., None] if np.ndim(scale) else scale

        def solve(J):
            JT = np.swapaxes(J, -1, -2)
            A = JT @ J + (o.damping + o.hand_regularization) * eyek
            b = -_mv(JT, r) + o.hand_regularization * (ref - q)
            return np.linalg.solve(A, b[..., None])[..., 0] * scale

        dq = active_set(solve, J, q, lo, hi, 2 if o.hand_active_set else 1)
        return limited_step(q, dq, o.max_step, lo, hi)


class VectorObjective(HandObjective):
    """The wrist -> fingertip vectors onto the target's (the tips are already wrist-relative).
    Missing tips weigh 0."""

    name = "vector"

    def evaluate(self, tips, rows=...):
        cost, term = self._term(tips, self.target[rows], self.weight[rows], False)
        return cost, [term]


class DexPilotObjective(VectorObjective):
    """The vector objective plus the four thumb -> finger vectors (DexPilot).

    A pair weighs ``pair_weight`` (x 4 where the target pair is closer than ``pinch_distance``: a
    pinch is kept closed), 0 where either tip is missing.
    """

    name = "dexpilot"

    def __init__(self, target, valid, options):
        super().__init__(target, valid, options)
        o, w = options, self.weight
        self.pairs = target[..., 1:, :] - target[..., :1, :]
        self.pair_weight = (
            o.pair_weight * (1.0 + 3.0 * (norm(self.pairs) < o.pinch_distance)) * (w[..., 1:] * w[..., :1])
        )

    def evaluate(self, tips, rows=...):
        cost, terms = super().evaluate(tips, rows)
        v = tips[..., 1:, :] - tips[..., :1, :]
        cp, term = self._term(v, self.pairs[rows], self.pair_weight[rows], True)
        return cost + cp, [*terms, term]


OBJECTIVES: dict[str, type[HandObjective]] = {c.name: c for c in (VectorObjective, DexPilotObjective)}
