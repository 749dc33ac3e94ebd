"""Branch repair: where a sequence's arm solution jumps, follow solution tracks through it instead.

The batched solver (`ik.Retargeter`) solves the frames of a sequence in parallel, warm-started
coarse to fine. A 7-joint arm aiming at a 6-D wrist pose has a one-dimensional self-motion per
IK branch (wide-range joints give several branches), and those parallel solves can land on other
points of it from one frame to the next: the arm jumps although the wrist target moves smoothly.
A plain warm-started walk (each frame from the previous one's solution) does not fix this: the
least-squares step drifts along the self-motion and runs into the joint limits.

Here, only where the solution jumps (a per-frame arm step far above what the wrist target's own
motion asks for: `jumps`), a window around the jumps is re-solved as a set of tracks, all of them
advanced one frame per step in one batched solve: K forward from the window's first frame and K
backward from its last (one from the fast solution there, the rest from random in-limit seeds),
each warm-started from its previous frame and pushed away from the joint limits in the null space
(`_push`). A track that loses its target (a limit, a singularity) or merges into another one is
restarted from a random seed. Every frame then has up to 2K + 1 solutions (the exact tracks and
the fast solution itself), and a Viterbi pass picks the sequence with the smallest sum of step^4
(close to the smallest largest step, smooth elsewhere), joined to the unchanged frames at the
window's ends; the chosen states are polished to the solver's tolerance, all frames at once. The
repair is kept only where it lowers the window's largest step and misses no frame the fast
solution reached; while jumps remain, the window grows (up to the whole run of valid frames).
Smooth solutions pay for the detector only (one diff per arm).
"""

from __future__ import annotations

import numpy as np


def jumps(qa: np.ndarray, target: np.ndarray, valid: np.ndarray, opt) -> np.ndarray:
    """(T - 1,) bool: the step from frame t to t + 1 jumps.

    A step jumps when it exceeds ``jump_floor`` + ``jump_ratio`` x the wrist target's own motion in
    radians (rotation angle + translation / ``jump_lever``): a smooth joint path moves its joints
    about as much as its wrist (<= 1.2x on the official robots' random smooth paths).
    """
    d = np.abs(np.diff(qa, axis=0)).max(-1)
    dp = np.linalg.norm(np.diff(target[:, :3, 3], axis=0), axis=-1)
    R = target[:, :3, :3]
    c = (np.einsum("tij,tij->t", R[1:], R[:-1]) - 1.0) * 0.5
    motion = dp / opt.jump_lever + np.arccos(np.clip(c, -1.0, 1.0))
    return (d > opt.jump_floor + opt.jump_ratio * motion) & valid[1:] & valid[:-1]


def _push(lo, hi, gain):
    """Null-space reference that pushes joints away from their limits (u^7: ~0 mid-range)."""
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)

    def ref(qa):
        u = (qa - mid) / half
        return qa - gain * half * u**7

    return ref


def _largest_step(path, before, after) -> float:
    steps = [np.abs(np.diff(path, axis=0)).max(-1)] if len(path) > 1 else []
    if before is not None:
        steps.append(np.abs(path[0] - before).max(keepdims=True))
    if after is not None:
        steps.append(np.abs(path[-1] - after).max(keepdims=True))
    return float(np.concatenate(steps).max()) if steps else 0.0


class BranchRepair:
    def __init__(self, solver):
        self.sv = solver
        self.opt = solver.opt

    def run(self, s, q, target, valid, pe, re):
        """Repair the jumps of arm ``s`` in place: q (T, nq), target (T, 4, 4), valid (T,), pe/re (T,)."""
        o, sv = self.opt, self.sv
        idx = sv.arm[s]["q"]
        jump = jumps(q[:, idx], target, valid, o)
        if not jump.any():
            return q, pe, re
        rng = np.random.default_rng(0)
        # runs of valid frames: a window never crosses a missing target (the arm is held there) or one
        # the fast solution misses by far (unreachable: no track would reach it either; a near miss
        # is often a local minimum next to a jump, which the tracks then fix)
        v = np.r_[False, valid & (pe + o.rotation_weight * re <= o.repair_unreachable), False]
        starts, ends = np.nonzero(v[1:] & ~v[:-1])[0], np.nonzero(~v[1:] & v[:-1])[0] - 1
        for r0, r1 in zip(starts, ends):
            margin = o.repair_margin
            while True:
                j = np.nonzero(jump[r0:r1])[0] + r0  # steps j -> j + 1 inside the run
                if len(j) == 0:
                    break
                a, b = max(r0, j[0] - margin), min(r1, j[-1] + 1 + margin)
                self._window(s, q, target, pe, re, a, b, rng)
                jump = jumps(q[:, idx], target, valid, o)
                if (a == r0 and b == r1) or not jump[r0:r1].any():
                    break
                margin *= 4
        return q, pe, re

    def _window(self, s, q, target, pe, re, a, b, rng):
        o, sv, rb = self.opt, self.sv, self.sv.robot
        idx = sv.arm[s]["q"]
        n = len(idx)
        lo, hi = rb.lower[idx], rb.upper[idx]
        ref = _push(lo, hi, o.repair_push)
        wr = o.rotation_weight
        tol = 5 * (o.tol_position + wr * o.tol_rotation)
        T = q.shape[0]
        L = b - a + 1
        K = o.repair_tracks
        tg = target[a : b + 1]
        # rows 0..K-1 forward (frame a + i at step i), K..2K-1 backward (frame b - i)
        frame_of = np.r_[np.zeros(K, dtype=np.int64), np.full(K, L - 1)]
        sign = np.r_[np.ones(K, dtype=np.int64), -np.ones(K, dtype=np.int64)]
        Q = np.repeat(q[a : a + 1], 2 * K, 0)
        Q[:, idx] = lo + (hi - lo) * rng.random((2 * K, n))
        Q[0, idx], Q[K, idx] = q[a, idx], q[b, idx]  # one track each way starts on the fast solution
        Hq = np.zeros((L, 2 * K, n))
        Hp = np.full((L, 2 * K), np.inf)
        Hr = np.full((L, 2 * K), np.inf)
        fresh = np.ones(2 * K, dtype=bool)
        for i in range(L):
            f = frame_of + sign * i
            if fresh.any():
                # new tracks (and the first frame): from their seeds, with more iterations
                Q[fresh], _, _ = sv._arm_iterate(s, Q[fresh], tg[f[fresh]], o.repair_restart_iterations, ref)
            Q, ep, er = sv._arm_iterate(s, Q, tg[f], o.repair_iterations, ref)
            Hq[f, np.arange(2 * K)] = Q[:, idx]
            Hp[f, np.arange(2 * K)], Hr[f, np.arange(2 * K)] = ep, er
            # lost its target, or merged into another track of its direction (the push gathers them
            # toward the middle of the self-motion): restart from a random seed at the next frame
            fresh = ep + wr * er > tol
            for rows in (slice(0, K), slice(K, 2 * K)):
                d = np.abs(Q[rows, None, idx] - Q[None, rows, idx]).max(-1)
                fresh[rows] |= (np.triu(d < o.repair_merge, 1) & ~fresh[rows][:, None]).any(0)
            Q[np.ix_(fresh, idx)] = lo + (hi - lo) * rng.random((int(fresh.sum()), n))
        # candidates: the tracks and the fast solution (state 2K)
        Hq = np.concatenate([Hq, q[a : b + 1, None, idx]], 1)
        Hp = np.concatenate([Hp, pe[a : b + 1, None]], 1)
        Hr = np.concatenate([Hr, re[a : b + 1, None]], 1)
        exact = Hp + wr * Hr <= tol
        exact[:, -1] |= ~exact.any(1)  # nothing exact (unreachable): the fast solution stands
        pen = np.where(exact, 0.0, 1e9)  # above any sum of step^4 (2 pi)^4 x frames
        before = q[a - 1, idx] if a > 0 else None
        after = q[b + 1, idx] if b + 1 < T else None
        step4 = np.abs(Hq[1:, None] - Hq[:-1, :, None]).max(-1) ** 4  # (L - 1, S, S): from, to
        D = pen[0].copy()
        if before is not None:
            D += np.abs(Hq[0] - before).max(-1) ** 4
        back = np.zeros((L, Hq.shape[1]), dtype=np.int64)
        for t in range(1, L):
            tot = D[:, None] + step4[t - 1]
            back[t] = tot.argmin(0)
            D = tot[back[t], np.arange(tot.shape[1])] + pen[t]
        if after is not None:
            D += np.abs(Hq[-1] - after).max(-1) ** 4
        path = np.zeros(L, dtype=np.int64)
        path[-1] = D.argmin()
        for t in range(L - 1, 0, -1):
            path[t - 1] = back[t, path[t]]
        rows = np.arange(L)
        # polish the chosen states to the solver's tolerance, all frames at once (no posture pull:
        # they stay where the tracks put them on the self-motion)
        cand = q[a : b + 1].copy()
        cand[:, idx] = Hq[rows, path]
        cand, ep, er = sv._arm_iterate(s, cand, tg, o.iterations, lambda qa: qa)
        new = cand[:, idx]
        good = (ep + wr * er <= np.maximum(tol, pe[a : b + 1] + wr * re[a : b + 1])).all()
        if good and _largest_step(new, before, after) < _largest_step(q[a : b + 1, idx], before, after):
            q[a : b + 1, idx] = new
            pe[a : b + 1], re[a : b + 1] = ep, er
