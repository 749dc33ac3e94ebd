"""One arm of the batched solver: its wrist onto target poses, all frames at once (numpy).

Damped least squares on the 6-D wrist error (`objectives.WristPose`), every frame in parallel; frames
leave the active set once converged. A null-space term pulls toward the nominal posture blended with
the neighbouring frames' solutions (posture regularisation and temporal smoothness without biasing
the task). Frames that do not converge are re-solved from their neighbours' solutions and a few random
seeds, keeping the best; where consecutive frames jump to another IK branch the later one is re-solved
from the earlier one's posture; smoothing passes then settle redundant or unreachable frames on their
neighbours' posture.
"""

from __future__ import annotations

import numpy as np

from .kinematics import Plan, cross, joint_axes
from .objectives import WristPose, norm


class Arm:
    """The joints that move one wrist (``groups.<side>_arm``) and the solver over them.

    ``q``: their q indices; ``plan``: FK of the canonical wrist frame (root frame) with the joints'
    poses for the Jacobian; ``axes``/``prism``: joint axes and which are prismatic; ``origin``: the
    first arm joint at the nominal posture (root frame, m); ``reach``: an upper bound on the wrist's
    distance from it (m).
    """

    def __init__(self, robot, side: str, qjoint: dict[int, int], task: WristPose):
        tree, cfg, h = robot.tree, robot.config, robot.hands[side]
        self.robot, self.side, self.task, self.opt = robot, side, task, task.opt
        self.q = robot.groups[f"{side}_arm"]
        mimic_set = set(robot.mimic_joint.tolist())
        try:
            path = tree.ancestors(h.wrist_joint, 0)
        except ValueError:  # pragma: no cover
            path = []
        for k in self.q:
            if k in mimic_set:
                raise ValueError(f"{cfg.source}: arm joint '{robot.joint_names[k]}' is a mimic joint")
            if qjoint[k] not in path:
                raise ValueError(
                    f"{cfg.source}: groups.{side}_arm: joint '{robot.joint_names[k]}' does not move the wrist"
                )
        jj = [qjoint[k] for k in self.q]
        self.plan = Plan(tree, [(h.wrist_joint, h.wrist_in_joint)], 0, jj, model=robot.model)
        # reach: the arm's joint origins are rigidly spaced, so their summed spacing (to the
        # wrist) bounds how far from the first arm joint the wrist can get; beyond it a target
        # is surely unreachable and restarts are pointless (and would only jitter the output)
        frn, jsn = self.plan.run(robot.nominal_q[None], batched=True)
        pts = np.concatenate([jsn[0, :, :3, 3], frn[0, :1, :3, 3]])
        self.reach = np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum()
        self.origin = pts[0]
        self.axes = tree.axis[jj]
        self.prism = tree.prismatic[jj]
        self.has_prism = bool(self.prism.any())

    def error(self, qf, target):
        """qf (N, nq) -> wrist pose (N, 4, 4), joint poses, position and rotation errors (N, 3)."""
        fr, js = self.plan.run(qf)
        P = fr[:, 0]
        ep, er = self.task.error(target, P)
        return P, js, ep, er

    def jacobian(self, js, P):
        """The weighted wrist Jacobian (N, n, 6), joints as rows, from joint poses js and the wrist P."""
        a, org = joint_axes(js, self.axes)
        p = P[:, None, :3, 3]
        if self.has_prism:
            pr = self.prism[None, :, None]
            Jp, Jr = np.where(pr, a, cross(a, p - org)), np.where(pr, 0.0, a)
        else:
            Jp, Jr = cross(a, p - org), a
        return self.task.jacobian(Jp, Jr)

    def iterate(self, qf, target, iters, ref_fn=None):
        """qf (N, nq) full configurations (only arm columns change) -> updated qf, |ep|, |er|.

        ``ref_fn(qa)`` gives the null-space reference of every frame from the arm joints (N, n)
        (default: the nominal posture). Frames leave the active set once converged, so the cost
        falls as they do.
        """
        task = self.task
        idx = self.q
        lo, hi = self.robot.lower[idx], self.robot.upper[idx]
        nom = self.robot.nominal_q[idx]
        Nf = qf.shape[0]
        act = np.arange(Nf)
        prev_cost = np.full(Nf, np.inf)
        last_qa = qf[:, idx].copy()
        pe_all, re_all = np.zeros(Nf), np.zeros(Nf)
        dirty = np.ones(Nf, dtype=bool)  # moved since its error was last evaluated
        for _ in range(iters):
            if len(act) == 0:
                break
            qa_full = qf[act]
            P, js, ep, er = self.error(qa_full, target[act])
            pe, re = norm(ep), norm(er)
            cost = task.cost(pe, re)
            done = task.converged(pe, re)
            # no progress (a local minimum against the limits, or oscillation): undo a step that made
            # it worse (keep the best posture found, whose errors are already stored) and leave the
            # frame to the restarts
            worse = cost > prev_cost[act]
            better = act[~worse]
            pe_all[better], re_all[better] = pe[~worse], re[~worse]
            dirty[act] = False
            if worse.any():
                qf[act[worse][:, None], idx] = last_qa[act[worse]]
            done |= cost > 0.999 * prev_cost[act]
            prev_cost[act] = np.minimum(cost, prev_cost[act])
            if done.any():
                keep = ~done
                act, P, ep, er, qa_full = act[keep], P[keep], ep[keep], er[keep], qa_full[keep]
                js = js[keep]
            if len(act) == 0:
                break
            J = self.jacobian(js, P).transpose(0, 2, 1)  # (N, 6, n)
            qa = qa_full[:, idx]
            ref = nom if ref_fn is None else ref_fn(qf[:, idx])[act]
            qn = task.step(J, task.residual(ep, er), qa, ref, lo, hi)
            last_qa[act] = qa
            qf[act[:, None], idx] = qn
            step = np.abs(qn - qa).max(-1)
            # a step this small changes the error by well under a micrometre: no re-evaluation
            dirty[act] = step > 1e-7
            # stalled (against the limits or at the nearest reachable pose): stop iterating it
            act = act[step > 1e-7]
        if dirty.any():
            d = np.nonzero(dirty)[0]
            _, _, ep, er = self.error(qf[d], target[d])
            pe_all[d], re_all[d] = norm(ep), norm(er)
        return qf, pe_all, re_all

    def solve(self, q, target, valid, q0, random_restarts=True, thorough=False):
        """The arm's joints of q (T, nq) onto the wrist targets (T, 4, 4) where ``valid`` (T,); invalid
        frames hold q0's. -> q, |ep| (T,) m, |er| (T,) rad.

        ``random_restarts``: random in-limit seeds for frames left off target; ``thorough`` (unrelated
        frames): a second round from the nominal posture and more seeds.
        """
        o, task = self.opt, self.task
        idx = self.q
        T = q.shape[0]
        lo, hi = self.robot.lower[idx], self.robot.upper[idx]
        nom = self.robot.nominal_q[idx]
        # invalid frames: aim at where the initial posture already is (zero error, held)
        held = q0.copy()
        fr, _ = self.plan.run(held)
        target = np.where(valid[:, None, None], target, fr[:, 0])

        def ref_fn(qa):
            if o.smooth <= 0 or qa.shape[0] != T or T < 3:
                return np.broadcast_to(nom, qa.shape)
            nb = qa.copy()
            nb[1:-1] = 0.5 * (qa[:-2] + qa[2:])
            nb[0], nb[-1] = qa[1], qa[-2]
            return (1 - o.smooth) * nom + o.smooth * nb

        q, ep, er = self.iterate(q, target, o.iterations, ref_fn)
        near = np.linalg.norm(target[:, :3, 3] - self.origin, axis=-1) <= self.reach
        rng = np.random.default_rng(0)
        # round 0: the neighbouring frames' solutions and a few random in-limit seeds; round 1 (unrelated
        # frames only, still off target: local minima of wide-range arms such as G1's) the nominal
        # posture and twice as many random seeds. Not in sequences: there the coarsest level's round 0
        # picks the branch, and human targets beyond reach would pay for it at every call.
        for rnd in range(2 if thorough and random_restarts else 1):
            bad = near & ((ep > o.tol_position * 5) | (er > o.tol_rotation * 5))
            if not bad.any() or o.restarts <= 0:
                break
            bi = np.nonzero(bad)[0]
            if rnd == 0:
                seeds = [q[np.clip(bi - 1, 0, T - 1)][:, idx], q[np.clip(bi + 1, 0, T - 1)][:, idx]]
                n_rand = o.restarts if random_restarts else 0
            else:
                seeds = [np.broadcast_to(nom, (len(bi), len(idx)))]
                n_rand = 2 * o.restarts
            seeds += [lo + (hi - lo) * rng.random((len(bi), len(idx))) for _ in range(n_rand)]
            K = len(seeds)
            qs = np.tile(q[bi], (K, 1))
            qs[:, idx] = np.concatenate(seeds, 0)
            tg = np.tile(target[bi], (K, 1, 1))
            qs, ep2, er2 = self.iterate(qs, tg, o.iterations)
            cost = task.cost(ep2, er2).reshape(K, len(bi))
            best = cost.argmin(0)
            cur = task.cost(ep[bi], er[bi])
            # switch only for a clear gain: a marginal one is not worth leaving the neighbours' branch
            better = cost[best, np.arange(len(bi))] < cur - 1e-3
            pick = qs.reshape(K, len(bi), -1)[best, np.arange(len(bi))]
            q[bi[better]] = pick[better]
            _, _, ep_b, er_b = self.error(q[bi], target[bi])
            ep[bi], er[bi] = np.linalg.norm(ep_b, axis=-1), np.linalg.norm(er_b, axis=-1)
        # only this arm's joints (the other side, solved earlier, keeps its solution)
        inv = np.nonzero(~valid)[0][:, None]
        q[inv, idx] = np.where(np.isfinite(held[inv, idx]), held[inv, idx], q[inv, idx])
        if T > 1 and o.chain_budget > 0:
            self._chain(q, target, valid, ep, er)
        if T >= 3 and o.smooth_passes > 0:
            self._smooth(q, target, valid, ep, er, ref_fn)
        return q, ep, er

    def _chain(self, q, target, valid, ep, er):
        """Branch continuity, in place: where consecutive frames jump (another IK branch), re-solve the
        later frame from the earlier one's posture and keep that if it is as good; this walks along the
        jump's segment, so it is capped per call (``chain_budget``)."""
        o, task, idx = self.opt, self.task, self.q
        T = q.shape[0]
        cost = task.cost(ep, er)
        budget = o.chain_budget
        tried = np.zeros(T, dtype=bool)  # re-solved from its predecessor's current posture
        # all jumping frames at once, in rounds: a frame whose predecessor was replaced is tried again
        # (from the new posture), so a jump's segment is walked as the one-by-one version did
        while budget > 0:
            jump = np.zeros(T, dtype=bool)
            jump[1:] = (np.abs(np.diff(q[:, idx], axis=0)).max(-1) > o.chain_jump) & valid[1:]
            ci = np.nonzero(jump & ~tried)[0][:budget]
            if len(ci) == 0:
                break
            budget -= len(ci)
            cand = q[ci].copy()
            cand[:, idx] = q[ci - 1][:, idx]
            cand, e1, e2 = self.iterate(cand, target[ci], o.iterations)
            c1 = task.cost(e1, e2)
            # as good, up to a small absolute and (for unreachable targets) relative slack
            ok = c1 <= cost[ci] * (1 + o.smooth_relative) + o.smooth_tolerance
            tried[ci] = True
            k = ci[ok]
            q[k] = cand[ok]
            ep[k], er[k], cost[k] = e1[ok], e2[ok], c1[ok]
            tried[k[k + 1 < T] + 1] = False

    def _smooth(self, q, target, valid, ep, er, ref_fn):
        """Smoothing passes, in place: start every frame from the mean of itself and its neighbours and
        keep the result wherever the task error does not grow (redundant or unreachable frames settle on
        their neighbours' posture; reachable ones come back to an exact solution on the same branch)."""
        o, task, idx = self.opt, self.task, self.q
        cost = task.cost(ep, er)
        for _ in range(o.smooth_passes):
            qa = q[:, idx]
            start = qa.copy()
            start[1:-1] = 0.25 * qa[:-2] + 0.5 * qa[1:-1] + 0.25 * qa[2:]
            # only frames the averaging moves noticeably (elsewhere the pass would come back to
            # where it started): on smooth reachable motion that is almost none
            sel = np.nonzero(valid & (np.abs(start - qa).max(-1) > o.smooth_skip))[0]
            if len(sel) == 0:
                break
            ref_sel = ref_fn(qa)[sel]  # the neighbours' reference at the start of the pass
            qs = q[sel].copy()
            qs[:, idx] = start[sel]
            qs, ep2, er2 = self.iterate(qs, target[sel], o.smooth_iterations, lambda _qa, r=ref_sel: r)
            c2 = task.cost(ep2, er2)
            ok = c2 <= cost[sel] * (1 + o.smooth_relative) + o.smooth_tolerance
            k = sel[ok]
            q[k] = qs[ok]
            ep[k], er[k], cost[k] = ep2[ok], er2[ok], c2[ok]
