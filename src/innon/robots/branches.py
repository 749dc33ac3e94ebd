"""Branch repair: where a sequence's arm solution jumps, follow solution tracks through it instead.

The batched solver (`ik.Retargeter`) solves the frames of a sequence in parallel, warm-started
coarse to fine. A 7-joint arm aiming at a 6-D wrist pose has a one-dimensional self-motion per
IK branch (wide-range joints give several branches), and those parallel solves can land on other
points of it from one frame to the next: the arm jumps although the wrist target moves smoothly.
A plain warm-started walk (each frame from the previous one's solution) does not fix this: the
least-squares step drifts along the self-motion and runs into the joint limits.

Here, only where the solution jumps (a per-frame arm step far above what the wrist target's own
motion asks for: `jumps`), a window around the jumps is re-solved from candidate solutions of every
frame, in two ways, all frames at once:

- tracks: K forward from the window's first frame and K backward from its last (one from the fast
  solution there, the rest from random in-limit seeds), each warm-started from its previous frame and
  pushed away from the joint limits in the null space (`_push`); one that loses its target or merges
  into another one restarts from a random seed. They follow a branch through time.
- sweeps (`_sweep`): the fast solution and its Euler flips (`euler_flips`: e.g. shoulder yaw / elbow /
  wrist yaw turned the other way, another IK branch) made exact, then stepped along the self-motion
  (the Jacobian's null vector) both ways, made exact after each step. They cover each frame's
  branches along their whole length. On GR1-T1 (elbow sign and shoulder flips, the wrist's narrow
  roll/pitch range splitting the self-motion) the tracks alone die or miss the true path; the sweeps
  alone miss branches the flips do not reach, which the tracks find.

The candidates (one per joint-space cell) go through a Viterbi pass that picks the sequence with the
smallest sum of step^4 (close to the smallest largest step, smooth elsewhere), joined to the
unchanged frames at the window's ends; a fine sweep around that choice and a second Viterbi pass
remove the cells' spacing; the result is polished to the solver's tolerance and smoothed along the
self-motion (each frame re-solved from its neighbours' mean where it stays exact: this evens out the
kinks where the self-motion gains a dimension, a straight arm's two yaws in line). The repair is kept
only where it lowers the window's largest step and misses no frame the fast solution reached; while
jumps remain, the window grows (up to the whole run of valid frames). Smooth solutions pay for the
detector only (one diff per arm).
"""

from __future__ import annotations

import itertools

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


_DROP = np.array([[j for j in range(7) if j != i] for i in range(7)])
_ALT = np.array([(-1.0) ** i for i in range(7)])


def _largest_step(path, before, after) -> float:
    steps = [np.abs(np.diff(path, axis=0)).max(-1)] if len(path) > 1 else []
    if before is not None:
        steps.append(np.abs(path[0] - before).max(keepdims=True))
    if after is not None:
        steps.append(np.abs(path[-1] - after).max(keepdims=True))
    return float(np.concatenate(steps).max()) if steps else 0.0


def euler_flips(axes: np.ndarray) -> list[tuple[int, str]]:
    """Consecutive joint triples (k, k+1, k+2) whose world axes at q = 0 form an Euler triple.

    'zyz' (first and third parallel, the middle one perpendicular): (a + pi, -b, c + pi) turns the
    three the same way; 'xyz' (pairwise perpendicular neighbours): (a + pi, pi - b, c + pi). Exact
    only where the three axes meet in a point; elsewhere the flipped posture is a seed on (near) the
    other IK branch, which the solver then makes exact.
    """
    out = []
    for k in range(len(axes) - 2):
        x, y, z = axes[k], axes[k + 1], axes[k + 2]
        if abs(x @ y) > 1e-6 or abs(y @ z) > 1e-6:
            continue
        if abs(abs(x @ z) - 1.0) < 1e-6:
            out.append((k, "zyz"))
        elif abs(x @ z) < 1e-6:
            out.append((k, "xyz"))
    return out


def flip_seeds(qa: np.ndarray, flips, lo, hi) -> np.ndarray:
    """(F, T, n): qa (T, n) and every combination of its Euler flips, wrapped by 2 pi into the limits."""
    seeds = [qa]
    for m in range(1, len(flips) + 1):
        for combo in itertools.combinations(flips, m):
            x = qa.copy()
            for k, kind in combo:
                x[:, k] += np.pi
                x[:, k + 2] += np.pi
                x[:, k + 1] = -x[:, k + 1] if kind == "zyz" else np.pi - x[:, k + 1]
            # the 2 pi shift that lands in the limits (a wide-range joint has one), else clipped
            c = np.stack([x, x - 2 * np.pi, x + 2 * np.pi], -1)
            ok = (c >= lo[:, None]) & (c <= hi[:, None])
            pick = np.where(ok.any(-1), ok.argmax(-1), 0)
            seeds.append(np.clip(np.take_along_axis(c, pick[..., None], -1)[..., 0], lo, hi))
    return np.stack(seeds)


def dedupe(C: np.ndarray, ok: np.ndarray, cell: float) -> np.ndarray:
    """Per frame, one candidate per joint-space cell of side ``cell``: C (T, S, n), ok (T, S) -> keep (T, S)."""
    T, S, n = C.shape
    key = np.floor(np.where(ok[..., None], C, 0.0) / cell).astype(np.int64)
    rows = np.concatenate([np.repeat(np.arange(T), S)[:, None], key.reshape(T * S, n)], 1)
    sel = np.nonzero(ok.ravel())[0]
    _, first = np.unique(rows[sel], axis=0, return_index=True)
    keep = np.zeros(T * S, dtype=bool)
    keep[sel[first]] = True
    return keep.reshape(T, S)


def pack(C: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kept candidates of each frame moved to the front: (T, S', n) and their mask (T, S')."""
    width = max(int(keep.sum(1).max()), 1)
    order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
    return np.take_along_axis(C, order[..., None], 1), np.take_along_axis(keep, order, 1)


def _viterbi(Hq, exact, fast, fast_ok, before, after) -> np.ndarray:
    """The candidate sequence with the smallest sum of step^4 (max-norm; close to the smallest largest
    step, smooth elsewhere): Hq (L, S, n) with mask exact (L, S), plus the fast solution (L, n) as a
    last state (exact where fast_ok, or where nothing else is), joined to ``before`` / ``after``
    (n,) or None. Returns the chosen postures (L, n)."""
    L = Hq.shape[0]
    Hq = np.concatenate([np.where(exact[..., None], Hq, 0.0), fast[:, None]], 1)
    exact = np.concatenate([exact, (fast_ok | ~exact.any(1))[:, None]], 1)
    pen = np.where(exact, 0.0, 1e9)  # above any sum of step^4 (2 pi)^4 x frames
    D = pen[0].copy()
    if before is not None:
        D += np.abs(Hq[0] - before).max(-1) ** 4
    S = Hq.shape[1]
    back = np.zeros((L, S), dtype=np.int64)
    cols = np.arange(S)
    Hj = np.ascontiguousarray(Hq.transpose(0, 2, 1), dtype=np.float32)  # (L, n, S)
    for t in range(1, L):
        # max-norm step from each state at t - 1 to each at t (S x S, one frame at a time, joint by
        # joint: S reaches a few hundred)
        step = np.abs(Hj[t - 1, 0, :, None] - Hj[t, 0, None])
        for j in range(1, Hj.shape[1]):
            np.maximum(step, np.abs(Hj[t - 1, j, :, None] - Hj[t, j, None]), out=step)
        tot = D[:, None] + step.astype(np.float64) ** 4
        back[t] = tot.argmin(0)
        D = tot[back[t], cols] + pen[t]
    if after is not None:
        D += np.abs(Hq[-1] - after).max(-1) ** 4
    path = np.zeros(L, dtype=np.int64)
    path[-1] = D.argmin()
    for t in range(L - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return Hq[np.arange(L), path]


class BranchRepair:
    def __init__(self, solver):
        self.sv = solver
        self.opt = solver.opt
        self._flips: dict = {}

    def run(self, s, q, target, valid, pe, re):
        """Repair the jumps of arm ``s`` in place: q (T, nq), target (T, 4, 4), valid (T,), pe/re (T,)."""
        o, sv = self.opt, self.sv
        idx = sv.arm[s].q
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

    def _null(self, s, qf):
        """Unit (max-norm) self-motion direction of a 7-joint arm ``s`` at qf (N, nq).

        The null vector of the 6 x 7 Jacobian by cofactors (v_i = (-1)^i det of J without column i):
        batched 6 x 6 determinants, cheaper than an SVD and continuous in q (no sign flips of its own).
        """
        A = self.sv.arm[s]
        fr, js = A.plan.run(qf)
        J = A.jacobian(js, fr[:, 0])  # (N, 7, 6): rows are joints
        minors = J[:, _DROP]  # (N, 7, 6, 6): J without joint i, transposed (same determinant)
        v = np.linalg.det(minors) * _ALT
        return v / np.maximum(np.abs(v).max(-1, keepdims=True), 1e-300)

    def _sweep(self, s, qf, tg, tol, step, steps, flips=True):
        """Exact solutions spread along every frame's self-motion, all frames at once.

        Seeds: qf (L, nq) and, with ``flips``, its Euler flips (`flip_seeds`: the other IK branches),
        made exact; from each, ``step`` rad (max-norm) along the Jacobian's null vector (keeping its
        sign), made exact again, both ways until a limit, a lost target or ``steps`` steps.
        Returns candidates (L, S, n) and their mask (L, S).
        """
        o, sv, rb = self.opt, self.sv, self.sv.robot
        idx = sv.arm[s].q
        n = len(idx)
        lo, hi = rb.lower[idx], rb.upper[idx]
        wr = o.rotation_weight
        L = qf.shape[0]
        if s not in self._flips:
            A = sv.arm[s]
            _, js = A.plan.run(np.zeros((1, rb.nq)))
            self._flips[s] = euler_flips((js[0, :, :3, :3] @ A.axes[..., None])[..., 0])
        seeds = flip_seeds(qf[:, idx], self._flips[s] if flips else [], lo, hi)
        F = len(seeds)
        Q = np.tile(qf, (F, 1))
        Q[:, idx] = seeds.reshape(F * L, n)
        tgF = np.tile(tg, (F, 1, 1))

        def hold(qa):  # no posture pull: the self-motion position is what the sweep controls
            return qa

        iters = o.repair_restart_iterations if flips else o.repair_sweep_iterations
        Q, ep, er = sv.arm[s].iterate(Q, tgF, iters, hold)
        ok = ep + wr * er <= tol
        # flips that converged to one posture: sweep it once
        ok = dedupe(Q[:, idx].reshape(F, L, n).transpose(1, 0, 2), ok.reshape(F, L).T, 0.5 * step).T.ravel()
        pts, oks = [Q[:, idx].copy()], [ok]
        if n == 7:  # a one-dimensional self-motion to sweep
            for sign in (1.0, -1.0):
                Qs, alive, prev = Q.copy(), ok.copy(), None
                for _ in range(steps):
                    al = np.nonzero(alive)[0]
                    if len(al) == 0:
                        break
                    v = self._null(s, Qs[al])
                    v *= sign if prev is None else np.where((v * prev[al]).sum(-1) < 0, -1.0, 1.0)[:, None]
                    if prev is None:
                        prev = np.zeros((F * L, n))
                    prev[al] = v
                    qa = Qs[al][:, idx] + step * v
                    inside = ((qa >= lo) & (qa <= hi)).all(-1)
                    Qa = Qs[al]
                    Qa[:, idx] = np.clip(qa, lo, hi)
                    Qa, ep, er = sv.arm[s].iterate(Qa, tgF[al], o.repair_sweep_iterations, hold)
                    Qs[al] = Qa
                    alive[al] = inside & (ep + wr * er <= tol)
                    pts.append(Qs[:, idx].copy())
                    oks.append(alive.copy())
        C = np.stack(pts).reshape(len(pts), F, L, n).transpose(2, 0, 1, 3).reshape(L, -1, n)
        M = np.stack(oks).reshape(len(oks), F, L).transpose(2, 0, 1).reshape(L, -1)
        return C, M

    def _window(self, s, q, target, pe, re, a, b, rng):
        o, sv, rb = self.opt, self.sv, self.sv.robot
        idx = sv.arm[s].q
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
        if K:  # one track each way starts on the fast solution
            Q[0, idx], Q[K, idx] = q[a, idx], q[b, idx]
        Hq = np.zeros((L, 2 * K, n))
        Hp = np.full((L, 2 * K), np.inf)
        Hr = np.full((L, 2 * K), np.inf)
        fresh = np.ones(2 * K, dtype=bool)
        for i in range(L if K else 0):
            f = frame_of + sign * i
            if fresh.any():
                # new tracks (and the first frame): from their seeds, with more iterations
                Q[fresh], _, _ = sv.arm[s].iterate(Q[fresh], tg[f[fresh]], o.repair_restart_iterations, ref)
            Q, ep, er = sv.arm[s].iterate(Q, tg[f], o.repair_iterations, ref)
            Hq[f, np.arange(2 * K)] = Q[:, idx]
            Hp[f, np.arange(2 * K)], Hr[f, np.arange(2 * K)] = ep, er
            # lost its target, or merged into another track of its direction (the push gathers them
            # toward the middle of the self-motion): restart from a random seed at the next frame
            fresh = ep + wr * er > tol
            for rows in (slice(0, K), slice(K, 2 * K)):
                d = np.abs(Q[rows, None, idx] - Q[None, rows, idx]).max(-1)
                fresh[rows] |= (np.triu(d < o.repair_merge, 1) & ~fresh[rows][:, None]).any(0)
            Q[np.ix_(fresh, idx)] = lo + (hi - lo) * rng.random((int(fresh.sum()), n))
        exact = Hp + wr * Hr <= tol
        before = q[a - 1, idx] if a > 0 else None
        after = q[b + 1, idx] if b + 1 < T else None
        fast_ok = pe[a : b + 1] + wr * re[a : b + 1] <= tol
        # coarse: the tracks and sweeps along each frame's self-motion from the fast solution and its
        # Euler flips (the IK branches), one candidate per cell (the sweeps of seeds on one branch overlap)
        if o.repair_sweep_steps >= 0:
            Cs, Ms = self._sweep(s, q[a : b + 1], tg, tol, o.repair_sweep_step, o.repair_sweep_steps)
            Hq, exact = np.concatenate([Hq, Cs], 1), np.concatenate([exact, Ms], 1)
        Hq, exact = pack(Hq, dedupe(Hq, exact, o.repair_cell))
        path = _viterbi(Hq, exact, q[a : b + 1, idx], fast_ok, before, after)
        if o.repair_fine_steps > 0:
            # fine: finer steps along the self-motion around the coarse choice (its spacing otherwise
            # shows as steps of up to a cell), Viterbi again
            cand = q[a : b + 1].copy()
            cand[:, idx] = path
            Cf, Mf = self._sweep(s, cand, tg, tol, o.repair_fine_step, o.repair_fine_steps, flips=False)
            # with the coarse candidates near the choice (where a fine sweep dies, e.g. at a singularity)
            near = exact & (np.abs(Hq - path[:, None]).max(-1) <= 2 * o.repair_cell)
            Hq, exact = pack(np.concatenate([Cf, Hq], 1), np.concatenate([Mf, near], 1))
            path = _viterbi(Hq, exact, q[a : b + 1, idx], fast_ok, before, after)
        # polish the chosen states to the solver's tolerance, all frames at once (no posture pull:
        # they stay where the candidates put them on the self-motion)
        cand = q[a : b + 1].copy()
        cand[:, idx] = path
        cand, ep, er = sv.arm[s].iterate(cand, tg, o.iterations, lambda qa: qa)
        bound = np.maximum(tol, pe[a : b + 1] + wr * re[a : b + 1])
        # smoothing along the self-motion: each frame from the mean of its neighbours, made exact again
        # (kept where it stays exact), all frames at once; it evens out what the candidates' spacing
        # leaves, and kinks where the self-motion gains a dimension (a straight arm: two yaws in line)
        for _ in range(o.repair_smooth_passes):
            qa = cand[:, idx]
            ext = np.concatenate(
                [qa[:1] if before is None else before[None], qa, qa[-1:] if after is None else after[None]]
            )
            start = 0.5 * (ext[:-2] + ext[2:])
            qs = cand.copy()
            qs[:, idx] = start
            qs, e1, e2 = sv.arm[s].iterate(qs, tg, o.repair_sweep_iterations + 2, lambda _qa, r=start: r)
            ok = e1 + wr * e2 <= bound
            cand[ok], ep[ok], er[ok] = qs[ok], e1[ok], e2[ok]
        new = cand[:, idx]
        good = (ep + wr * er <= bound).all()
        if good and _largest_step(new, before, after) < _largest_step(q[a : b + 1, idx], before, after):
            q[a : b + 1, idx] = new
            pe[a : b + 1], re[a : b + 1] = ep, er
