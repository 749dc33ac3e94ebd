"""Batched inverse kinematics and hand retargeting (numpy, all frames at once).

Arms: damped least squares on the 6-D wrist error (position, rotation), all frames solved in
parallel; a null-space term pulls toward the nominal posture blended with the neighbouring
frames' solutions (posture regularisation and temporal smoothness without biasing the task);
every step is clamped to the joint limits. Frames that do not converge are re-solved from
their neighbours' solutions (warm start along the sequence) and from a few random seeds,
keeping the best. Hands: Levenberg-Marquardt over the independent hand joints (mimic
joints folded into the Jacobian), vector objective (wrist->tips) or DexPilot-style (adds
thumb->finger vectors, weighted up when the pair pinches), per-finger scaling for human
sources. NaN or masked targets hold the initial posture; unreachable targets end at the
nearest posture found; both are flagged. Joints are never NaN and never outside the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from innon.space import FINGERS, SIDES, layout, rot6d_to_matrix, so3_log

from .config import Offset
from .kinematics import Plan

_ID6 = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])


@dataclass(frozen=True)
class IKOptions:
    iterations: int = 60
    hand_iterations: int = 40
    rotation_weight: float = 0.3  # metres per radian in the wrist error
    damping: float = 1e-4
    error_damping: float = 0.1  # damping grows with the error: cautious steps toward far/unreachable targets
    posture_gain: float = 0.05  # null-space pull toward the reference posture
    smooth: float = 0.5  # share of the neighbours' mean in that reference (0 = nominal only)
    max_step: float = 0.4  # rad per iteration per joint
    tol_position: float = 2e-4
    tol_rotation: float = np.deg2rad(0.1)
    reach_position: float = 0.01  # "reached" flags
    reach_rotation: float = np.deg2rad(5.0)
    reach_fingertip: float = 0.01
    restarts: int = 6
    # thumb->finger vectors (x4 when the target pair pinches); dex-retargeting weighs a finger pair 1/15
    # of a wrist vector (Huber, mostly linear here): 1/15 and 0.05 both measured in docs/ROBOTS.md
    pair_weight: float = 0.05
    huber_delta: float = 0.005  # m; 0 for plain least squares
    hand_progress: float = 1e-6  # a hand stops once a step lowers its loss by less than this share
    hand_active_set: bool = True  # hand joints pressed against a limit leave the step
    pinch_distance: float = 0.03
    hand_regularization: float = 1e-6  # pull toward the start posture (biases the fit: keep small)
    chain_jump: float = 0.5  # rad between consecutive frames that counts as a branch switch
    chain_budget: int = 64  # single-frame re-solves per arm and call for branch continuity
    smooth_relative: float = 0.05  # ... and relative slack (matters for unreachable targets)
    smooth_passes: int = 3
    smooth_skip: float = 0.01  # rad: a smoothing pass skips frames its averaging moves less than this
    smooth_iterations: int = 10
    smooth_tolerance: float = 2e-4  # m (+ rotation_weight x rad) of task error a smoothing step may cost
    sequence_step: float = 0.05  # m: median wrist-target step below which the input is a sequence
    coarse_stride: int = 8  # warm start: levels of every 8^k-th frame, coarse to fine
    single_frame: bool = True  # one frame: the Pinocchio single-frame solver (`single.py`)
    # branch repair of sequences (`branches.py`; robot actions: on human motion the unreachable frames
    # break the tracks and the repair costs seconds): only where a step jumps (> floor + ratio x the wrist
    # target's motion in rad, translation / lever); tracks per direction, frames either side, DLS
    # iterations per frame of a track, gain of the null-space push away from the limits
    branch_repair: tuple[str, ...] = ("robot",)  # the sources it runs for; () turns it off
    jump_floor: float = 0.04
    jump_ratio: float = 2.0
    jump_lever: float = 0.3
    repair_tracks: int = 12
    repair_margin: int = 128
    repair_iterations: int = 3
    repair_restart_iterations: int = (
        60  # for a random seed (fewer: many never converge; 20 lost 3 of 6 GR1 paths)
    )
    repair_push: float = 0.3
    repair_unreachable: float = 0.05  # m (+ rotation_weight x rad): frames missed by more are left out
    repair_merge: float = 0.02  # rad: a track this close to another one restarts elsewhere
    # sweeps along every frame's self-motion from the fast solution and its Euler flips (`branches.py`):
    # rad per step, steps each way (-1: no sweeps), DLS iterations per step; candidates are then
    # thinned to one per joint-space cell of this side (rad)
    repair_sweep_step: float = 0.1
    repair_sweep_steps: int = 20
    repair_sweep_iterations: int = 3
    repair_cell: float = 0.1
    repair_fine_step: float = 0.02  # ... then around the coarse choice: rad per step, steps each way
    repair_fine_steps: int = 6
    repair_smooth_passes: int = 10  # ... then smoothing along the self-motion (neighbours' mean, re-solved)


@dataclass(frozen=True)
class RetargetResult:
    q: np.ndarray  # (T, nq)
    reached: np.ndarray  # (T,) every valid target reached within the reach tolerances
    wrist_reached: np.ndarray  # (T, 2)
    hand_reached: np.ndarray  # (T, 2)
    target_valid: np.ndarray  # (T, 2, 2): [side, (wrist, hand)] the target was given and finite
    wrist_position_error: np.ndarray  # (T, 2) m
    wrist_rotation_error: np.ndarray  # (T, 2) rad
    fingertip_error: np.ndarray  # (T, 2, 5) m, against the (scaled) targets; NaN where invalid

    @property
    def unreachable(self) -> np.ndarray:
        return ~self.reached


def _rodrigues_axes(js, axes):
    """World axes and origins of joints: js (T, K, 4, 4), axes (K, 3) -> (T, K, 3), (T, K, 3)."""
    M = js
    a = (M[..., :3, :3] @ axes[..., None])[..., 0]
    return a, M[..., :3, 3]


class Retargeter:
    def __init__(self, robot, options: IKOptions | None = None):
        self.robot = robot
        self.opt = options or IKOptions()
        self._single = None
        tree = robot.tree
        self.qjoint = {int(tree.q_index[j]): j for j in range(1, len(tree.names))}
        mimic_set = set(robot.mimic_joint.tolist())
        cfg = robot.config
        fr, _ = robot._fk.run(robot.nominal_q[None])
        self.head_root = fr[0, 0]  # the head at the nominal posture (non-arm joints are held)
        self.arm = {}
        self.hand = {}
        for s in SIDES:
            h = robot.hands[s]
            arm_q = robot.groups[f"{s}_arm"]
            for k in arm_q:
                if k in mimic_set:
                    raise ValueError(f"{cfg.source}: arm joint '{robot.joint_names[k]}' is a mimic joint")
                try:
                    tree.ancestors(self.qjoint[k] if False else h.wrist_joint, 0)
                    path = tree.ancestors(h.wrist_joint, 0)
                except ValueError:  # pragma: no cover
                    path = []
                if self.qjoint[k] not in path:
                    raise ValueError(
                        f"{cfg.source}: groups.{s}_arm: joint '{robot.joint_names[k]}' does not move the wrist"
                    )
            jj = [self.qjoint[k] for k in arm_q]
            plan = Plan(tree, [(h.wrist_joint, h.wrist_in_joint)], 0, jj, model=robot.model)
            # reach: the arm's joint origins are rigidly spaced, so their summed spacing (to the
            # wrist) bounds how far from the first arm joint the wrist can get; beyond it a target
            # is surely unreachable and restarts are pointless (and would only jitter the output)
            frn, jsn = plan.run(robot.nominal_q[None], batched=True)
            pts = np.concatenate([jsn[0, :, :3, 3], frn[0, :1, :3, 3]])
            reach = np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum()
            self.arm[s] = {
                "q": arm_q,
                "plan": plan,
                "axes": tree.axis[jj],
                "prism": tree.prismatic[jj],
                "has_prism": bool(tree.prismatic[jj].any()),
                "origin": pts[0],
                "reach": reach,
            }
            if not h.tip_frames:
                continue
            hand_q = robot.groups[f"{s}_hand"]
            indep = h.independent
            S = np.zeros((len(hand_q), len(indep)))
            col = {int(k): i for i, k in enumerate(indep)}
            for r, k in enumerate(hand_q):
                if int(k) in col:
                    S[r, col[int(k)]] = 1.0
                else:
                    m = np.nonzero(robot.mimic_joint == k)[0]
                    src = int(robot.mimic_source[m[0]])
                    if src not in col:
                        raise ValueError(
                            f"{cfg.source}: mimic joint '{robot.joint_names[k]}' follows "
                            f"'{robot.joint_names[src]}', which is not in groups.{s}_hand"
                        )
                    S[r, col[src]] = robot.mimic_mult[m[0]]
            jj = [self.qjoint[int(k)] for k in hand_q]
            plan = Plan(tree, h.tip_frames, h.wrist_joint, jj, model=robot.model)
            # ancestry: does hand joint r move tip f?
            anc = np.zeros((5, len(hand_q)))
            for f, (tj, _) in enumerate(h.tip_frames):
                path = set(tree.ancestors(tj, h.wrist_joint))
                anc[f] = [j in path for j in jj]
            Wc = np.linalg.inv(h.wrist_in_joint)
            scale = np.array([cfg.hands[s].scale[f] for f in FINGERS])
            self.hand[s] = {
                "q": hand_q,
                "indep": indep,
                "S": S,
                "plan": plan,
                "axes": tree.axis[jj],
                "prism": tree.prismatic[jj],
                "anc": anc,
                "Wc": Wc,
                "scale": scale,
                "moff": _mimic_offsets(robot, hand_q),
            }

    # -- arms -----------------------------------------------------------------------------------
    def _arm_error(self, s, qf, target):
        A = self.arm[s]
        fr, js = A["plan"].run(qf)
        P = fr[:, 0]
        ep = target[:, :3, 3] - P[:, :3, 3]
        er = _rot_log(target[:, :3, :3] @ np.swapaxes(P[:, :3, :3], -1, -2))
        return P, js, ep, er

    def _arm_iterate(self, s, qf, target, iters, ref_fn=None):
        """qf (N, nq) full configurations (only arm columns change) -> updated qf, |ep|, |er|.

        Frames leave the active set once converged, so the cost falls as they do.
        """
        o = self.opt
        A = self.arm[s]
        idx = A["q"]
        lo, hi = self.robot.lower[idx], self.robot.upper[idx]
        nom = self.robot.nominal_q[idx]
        wr = o.rotation_weight
        n = len(idx)
        eye6 = np.eye(6)
        eyen = np.eye(n)
        prism = A["prism"][None, :, None]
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
            P, js, ep, er = self._arm_error(s, qa_full, target[act])
            pe, re = _norm(ep), _norm(er)
            cost = pe + wr * re
            done = (pe < o.tol_position) & (re < o.tol_rotation)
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
            a, org = _rodrigues_axes(js, A["axes"])
            p = P[:, None, :3, 3]
            if A["has_prism"]:
                Jp = np.where(prism, a, _cross(a, p - org))
                Jr = np.where(prism, 0.0, a)
            else:
                Jp, Jr = _cross(a, p - org), a
            J = np.concatenate([Jp, wr * Jr], -1).transpose(0, 2, 1)  # (N, 6, n)
            e = np.concatenate([ep, wr * er], -1)
            lam = o.damping + o.error_damping * np.sqrt((e * e).sum(-1))
            qa = qa_full[:, idx]
            ref = nom if ref_fn is None else ref_fn(qf[:, idx])[act]
            at_lo, at_hi = qa <= lo + 1e-9, qa >= hi - 1e-9
            for _pass in range(2):
                Jt = J.transpose(0, 2, 1)
                Jpinv = Jt @ np.linalg.inv(J @ Jt + lam[:, None, None] * eye6)  # (N, n, 6)
                N = eyen - Jpinv @ J
                dq = (Jpinv @ e[..., None])[..., 0] + o.posture_gain * (N @ (ref - qa)[..., None])[..., 0]
                # joints pressed against a limit leave the Jacobian (active-set step), once
                blocked = (at_lo & (dq < 0)) | (at_hi & (dq > 0))
                if _pass or not blocked.any():
                    break
                J = J * ~blocked[:, None, :]
            m = np.abs(dq).max(-1, keepdims=True)
            dq = dq * np.minimum(1.0, o.max_step / np.maximum(m, 1e-12))
            qn = np.minimum(np.maximum(qa + dq, lo), hi)
            last_qa[act] = qa
            qf[act[:, None], idx] = qn
            step = np.abs(qn - qa).max(-1)
            # a step this small changes the error by well under a micrometre: no re-evaluation
            dirty[act] = step > 1e-7
            # stalled (against the limits or at the nearest reachable pose): stop iterating it
            act = act[step > 1e-7]
        if dirty.any():
            d = np.nonzero(dirty)[0]
            _, _, ep, er = self._arm_error(s, qf[d], target[d])
            pe_all[d], re_all[d] = _norm(ep), _norm(er)
        return qf, pe_all, re_all

    def _solve_arm(self, s, q, target, valid, q0, random_restarts=True, thorough=False):
        o = self.opt
        idx = self.arm[s]["q"]
        T = q.shape[0]
        lo, hi = self.robot.lower[idx], self.robot.upper[idx]
        nom = self.robot.nominal_q[idx]
        # invalid frames: aim at where the initial posture already is (zero error, held)
        held = q0.copy()
        fr, _ = self.arm[s]["plan"].run(held)
        target = np.where(valid[:, None, None], target, fr[:, 0])

        def ref_fn(qa):
            if o.smooth <= 0 or qa.shape[0] != T or T < 3:
                return np.broadcast_to(nom, qa.shape)
            nb = qa.copy()
            nb[1:-1] = 0.5 * (qa[:-2] + qa[2:])
            nb[0], nb[-1] = qa[1], qa[-2]
            return (1 - o.smooth) * nom + o.smooth * nb

        q, ep, er = self._arm_iterate(s, q, target, o.iterations, ref_fn)
        near = np.linalg.norm(target[:, :3, 3] - self.arm[s]["origin"], axis=-1) <= self.arm[s]["reach"]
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
            qs, ep2, er2 = self._arm_iterate(s, qs, tg, o.iterations)
            cost = (ep2 + o.rotation_weight * er2).reshape(K, len(bi))
            best = cost.argmin(0)
            cur = ep[bi] + o.rotation_weight * er[bi]
            # switch only for a clear gain: a marginal one is not worth leaving the neighbours' branch
            better = cost[best, np.arange(len(bi))] < cur - 1e-3
            pick = qs.reshape(K, len(bi), -1)[best, np.arange(len(bi))]
            q[bi[better]] = pick[better]
            _, _, ep_b, er_b = self._arm_error(s, q[bi], target[bi])
            ep[bi], er[bi] = np.linalg.norm(ep_b, axis=-1), np.linalg.norm(er_b, axis=-1)
        # only this arm's joints (the other side, solved earlier, keeps its solution)
        inv = np.nonzero(~valid)[0][:, None]
        q[inv, idx] = np.where(np.isfinite(held[inv, idx]), held[inv, idx], q[inv, idx])
        # branch continuity: where consecutive frames jump (another IK branch), re-solve the later
        # frame from the earlier one's posture and keep that if it is as good; this walks along
        # the jump's segment, so it is capped per call
        if T > 1 and o.chain_budget > 0:
            cost = ep + o.rotation_weight * er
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
                cand, e1, e2 = self._arm_iterate(s, cand, target[ci], o.iterations)
                c1 = e1 + o.rotation_weight * e2
                # as good, up to a small absolute and (for unreachable targets) relative slack
                ok = c1 <= cost[ci] * (1 + o.smooth_relative) + o.smooth_tolerance
                tried[ci] = True
                k = ci[ok]
                q[k] = cand[ok]
                ep[k], er[k], cost[k] = e1[ok], e2[ok], c1[ok]
                tried[k[k + 1 < T] + 1] = False
        # smoothing passes: start every frame from the mean of itself and its neighbours and keep the
        # result wherever the task error does not grow (redundant or unreachable frames settle on
        # their neighbours' posture; reachable ones come back to an exact solution on the same branch)
        if T >= 3 and o.smooth_passes > 0:
            cost = ep + o.rotation_weight * er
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
                qs, ep2, er2 = self._arm_iterate(
                    s, qs, target[sel], o.smooth_iterations, lambda _qa, r=ref_sel: r
                )
                c2 = ep2 + o.rotation_weight * er2
                ok = c2 <= cost[sel] * (1 + o.smooth_relative) + o.smooth_tolerance
                k = sel[ok]
                q[k] = qs[ok]
                ep[k], er[k], cost[k] = ep2[ok], er2[ok], c2[ok]
        return q, ep, er

    # -- hands ----------------------------------------------------------------------------------
    def _hand_fk(self, s, qf):
        H = self.hand[s]
        fr, js = H["plan"].run(qf)
        Wc = H["Wc"]
        tips = fr[:, :, :3, 3] @ Wc[:3, :3].T + Wc[:3, 3]
        return tips, js

    def _solve_hand(self, s, q, target, tip_valid, objective):
        o = self.opt
        H = self.hand[s]
        hand_q, indep, S = H["q"], H["indep"], H["S"]
        lo, hi = self.robot.lower[indep], self.robot.upper[indep]
        w_all = tip_valid.astype(np.float64)
        pairs = objective == "dexpilot"
        Rc = H["Wc"][:3, :3]
        RcT_inv = np.linalg.inv(Rc).T
        moff = H["moff"]
        prism = H["prism"][None, None, :, None]
        k = len(indep)
        eyek = np.eye(k)
        if pairs:
            d_all = target[:, 1:] - target[:, :1]
            w_pair_all = (
                o.pair_weight
                * (1.0 + 3.0 * (_norm(d_all) < o.pinch_distance))
                * (w_all[:, 1:] * w_all[:, :1])
            )
        act = np.nonzero(tip_valid.any(-1))[0]
        ref = q[:, indep].copy()
        prev_cost = np.full(q.shape[0], np.inf)
        last_qi = q[:, indep].copy()
        tips_all = np.zeros(target.shape)
        step_scale = np.ones(q.shape[0])
        dirty = np.zeros(q.shape[0], dtype=bool)
        dirty[act] = True
        for _ in range(o.hand_iterations):
            if len(act) == 0:
                break
            qa = q[act]
            N = len(act)
            tips, js = self._hand_fk(s, qa)
            w_tip = w_all[act]
            r = (tips - target[act]) * w_tip[..., None]  # (N, 5, 3)
            a, org = _rodrigues_axes(js, H["axes"])  # in the wrist joint frame
            tips_j = (tips - H["Wc"][:3, 3]) @ RcT_inv  # canonical -> wrist joint frame
            lin = _cross(a[:, None], tips_j[:, :, None] - org[:, None])  # (N, 5, n, 3)
            if H["prism"].any():
                lin = np.where(prism, a[:, None], lin)
            lin = lin * H["anc"][None, :, :, None]
            # to the canonical frame, then fold the mimic joints into the independent ones
            Jt = (lin @ Rc.T).transpose(0, 1, 3, 2) @ S  # (N, 5, 3, k)
            # Huber loss per vector (robust to targets the hand cannot follow, as dex-retargeting's),
            # minimised by iteratively reweighted least squares: rows scaled by sqrt(weight)
            hw, cost = _huber(_norm(r), o.huber_delta)
            res = [(r * hw[..., None]).reshape(N, 15)]
            Js = [(Jt * (w_tip * hw)[..., None, None]).reshape(N, 15, k)]
            if pairs:
                w = w_pair_all[act]
                rp = ((tips[:, 1:] - tips[:, :1]) - d_all[act]) * w[..., None]
                hp, cp = _huber(_norm(rp), o.huber_delta)
                cost = cost + cp
                Jp = (Jt[:, 1:] - Jt[:, :1]) * (w * hp)[..., None, None]
                res.append((rp * hp[..., None]).reshape(N, 12))
                Js.append(Jp.reshape(N, 12, k))
            rr = np.concatenate(res, 1)
            JJ = np.concatenate(Js, 1)
            qi = qa[:, indep]
            worse = cost > prev_cost[act]
            tips_all[act[~worse]] = tips[~worse]
            dirty[act] = False
            if worse.any():
                # a step that made it worse: back to the best posture, retried next iteration with a
                # quarter of the step (from there), given up once the step has shrunk 64-fold
                back = act[worse]
                q[back[:, None], indep] = last_qi[back]
                q[back[:, None], hand_q] = last_qi[back] @ S.T + moff
                step_scale[back] *= 0.25
                retry = back[step_scale[back] > 1.0 / 64]
                dirty[back] = False
                keep = ~worse
                act, rr, JJ, qi, cost = act[keep], rr[keep], JJ[keep], qi[keep], cost[keep]
            else:
                retry = act[:0]
            # no real progress (a slow creep along a valley or against the limits): stop where it is
            if o.hand_progress > 0:
                go = ~(cost > (1 - o.hand_progress) * prev_cost[act])
                act, rr, JJ, qi, cost = act[go], rr[go], JJ[go], qi[go], cost[go]
            if len(act) == 0:
                act = retry
                continue
            prev_cost[act] = cost
            last_qi[act] = qi
            for _pass in range(2 if o.hand_active_set else 1):
                JT = JJ.transpose(0, 2, 1)
                A = JT @ JJ + (o.damping + o.hand_regularization) * eyek
                b = -(JT @ rr[..., None])[..., 0] + o.hand_regularization * (ref[act] - qi)
                dq = np.linalg.solve(A, b[..., None])[..., 0] * step_scale[act][:, None]
                # joints pressed against a limit leave the step (active set, as for the arms): the
                # others then take a full step instead of creeping along the clamped direction
                blocked = ((qi <= lo + 1e-9) & (dq < 0)) | ((qi >= hi - 1e-9) & (dq > 0))
                if _pass or not blocked.any():
                    break
                JJ = JJ * ~blocked[:, None, :]
            m = np.abs(dq).max(-1, keepdims=True)
            dq = dq * np.minimum(1.0, o.max_step / np.maximum(m, 1e-12))
            qn = np.minimum(np.maximum(qi + dq, lo), hi)
            q[act[:, None], indep] = qn
            q[act[:, None], hand_q] = qn @ S.T + moff
            # converged: the (clamped) step no longer moves any joint noticeably (the tips stored for
            # the diagnostics are then those before this last step: micrometres apart)
            moved = np.abs(qn - qi).max(-1) > 2e-5
            dirty[act] = moved
            act = np.concatenate([act[moved], retry])
        if dirty.any():
            d = np.nonzero(dirty)[0]
            tips_all[d] = self._hand_fk(s, q[d])[0]
        err = _norm(tips_all - target)
        return q, np.where(tip_valid, err, np.nan)

    # -- everything -------------------------------------------------------------------------------
    def solve(
        self,
        hc,
        mask=None,
        q_init=None,
        source: str = "robot",
        objective: str | None = None,
        warm_start: bool = True,
    ):
        """hc (T, 59) (+ mask (T, 59)) -> RetargetResult.

        ``source`` 'robot' (the default) takes the vector as this robot's own (robot data, or a policy's
        actions for it): the exact inverse of `Robot.forward`. 'human' puts human motion on the robot:
        the config's workspace mapping of the wrist targets and per-finger scaling of the fingertips.
        """
        rb = self.robot
        o = self.opt
        hc = np.asarray(hc, dtype=np.float64)
        if hc.ndim == 1:
            hc = hc[None]
        if hc.ndim != 2 or hc.shape[1] != layout.DIM:
            raise ValueError(f"{rb.name}: hc must be (T, {layout.DIM}), got {hc.shape}")
        T = hc.shape[0]
        mask = (
            np.ones(hc.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).reshape(hc.shape)
        )
        mask = mask & np.isfinite(hc)
        vec = np.where(mask, hc, 0.0)
        # rotations with a near-zero 6D column cannot be decoded: treat as invalid
        for s in SIDES:
            d6 = vec[:, layout.WRIST_ROTATION[s]]
            ok = (np.linalg.norm(d6[:, :3], axis=-1) > 1e-6) & (np.linalg.norm(d6[:, 3:], axis=-1) > 1e-6)
            mask[:, layout.WRIST[s]] &= ok[:, None]
        vec = np.where(mask, vec, 0.0)
        # decode only what IK needs (wrist poses, fingertips); the head is not a target
        wv = np.stack([mask[:, layout.WRIST[s]].all(-1) for s in SIDES], 1)
        tv = np.stack([mask[:, layout.FINGERTIPS[s]].reshape(T, 5, 3).all(-1) for s in SIDES], 1)
        R = rot6d_to_matrix(
            np.where(wv[..., None], np.stack([vec[:, layout.WRIST_ROTATION[s]] for s in SIDES], 1), _ID6)
        )
        wrists_in_head = np.zeros((T, 2, 4, 4))
        wrists_in_head[..., :3, :3] = R
        wrists_in_head[..., :3, 3] = np.stack([vec[:, layout.WRIST_POSITION[s]] for s in SIDES], 1)
        wrists_in_head[..., 3, 3] = 1.0
        fingertips = np.stack([vec[:, layout.FINGERTIPS[s]].reshape(T, 5, 3) for s in SIDES], 1)
        objective = objective or rb.config.hand_objective
        if objective not in ("vector", "dexpilot"):
            raise ValueError(f"objective must be 'vector' or 'dexpilot', got {objective!r}")
        if source not in ("human", "robot"):
            raise ValueError(f"source must be 'human' or 'robot', got {source!r}")
        # initial postures
        if q_init is None:
            q0 = np.tile(rb.nominal_q, (T, 1))
        else:
            q0 = np.asarray(q_init, dtype=np.float64)
            q0 = np.tile(q0, (T, 1)) if q0.ndim == 1 else q0.copy()
            if q0.shape != (T, rb.nq):
                raise ValueError(f"{rb.name}: q_init must be ({rb.nq},) or ({T}, {rb.nq}), got {q0.shape}")
            q0 = np.where(np.isfinite(q0), q0, rb.nominal_q)
        other = np.ones(rb.nq, dtype=bool)
        for g in ("left_arm", "right_arm", "left_hand", "right_hand"):
            other[rb.groups[g]] = False
        q0[:, other] = rb.nominal_q[other]
        q0 = rb.apply_mimic(rb.clip(q0))
        tips = fingertips
        if source == "human":
            tips = np.stack([tips[:, i] * self._scale(s)[:, None] for i, s in enumerate(SIDES)], 1)
        tg = {
            "wrist": self.wrist_targets(vec, mask, wrists_in_head, source),
            "wv": wv,
            "tips": tips,
            "tv": tv,
            "grip": vec[:, [layout.GRIPPER[s] for s in SIDES]],
            "gv": mask[:, [layout.GRIPPER[s] for s in SIDES]],
        }
        # warm start along the sequence, coarse to fine: solve every 512th, 64th, 8th frame (as many as the length allows), each
        # level started (and held, where a target is missing) from the joint-space interpolation of
        # the level above, so that neighbouring frames stay on the same IK branch
        # a sequence (consecutive wrist targets close) gets the coarse-to-fine warm start, random
        # restarts at its coarsest level only (they pick the branch; finer levels follow it);
        # unrelated frames are solved independently, each with random restarts
        sequence = False
        if T >= 2:
            wp = tg["wrist"][:, :, :3, 3]
            ok = tg["wv"][1:] & tg["wv"][:-1]
            if ok.any():
                sequence = bool(np.median(np.linalg.norm(np.diff(wp, axis=0), axis=-1)[ok]) < o.sequence_step)
        if T == 1 and o.single_frame:
            if self._single is None:
                from .single import SingleFrame

                self._single = SingleFrame(self)
            out = self._single.solve(tg, q0, objective)
            if out is not None:
                return self._result(*out, wv)
        strides, st_ = [], 1
        while warm_start and sequence and o.coarse_stride > 1 and T / (st_ * o.coarse_stride) >= 8:
            st_ *= o.coarse_stride
            strides.append(st_)
        q_start, q_hold = q0, q0
        prev_idx, prev_q = None, None
        t = np.arange(T)
        for k, stride in enumerate(strides[::-1]):
            ci = np.unique(np.r_[np.arange(0, T, stride), T - 1])
            if prev_idx is None:
                qs = q0[ci]
            else:
                qs = rb.apply_mimic(
                    rb.clip(np.stack([np.interp(ci, prev_idx, prev_q[:, j]) for j in range(rb.nq)], 1))
                )
            prev_q = self._run(
                {kk: v[ci] for kk, v in tg.items()},
                qs,
                qs if k else q0[ci],
                objective,
                random_restarts=k == 0,
            )[0]
            prev_idx = ci
        if prev_idx is not None:
            q_start = rb.apply_mimic(
                rb.clip(np.stack([np.interp(t, prev_idx, prev_q[:, j]) for j in range(rb.nq)], 1))
            )
            q_hold = q_start
        out = self._run(tg, q_start, q_hold, objective, random_restarts=not strides, thorough=not sequence)
        if sequence and source in o.branch_repair and T >= 3:
            out = self._repair_branches(tg, *out)
        return self._result(*out, wv)

    def _repair_branches(self, tg, q, pe, re, *rest):
        """Where an arm's solution jumps between frames, re-solve around the jump (`branches.py`)."""
        from .branches import BranchRepair

        rep = BranchRepair(self)
        pe, re = pe.copy(), re.copy()
        for i, s in enumerate(SIDES):
            wv = tg["wv"][:, i]
            q, pe[:, i], re[:, i] = rep.run(s, q, tg["wrist"][:, i], wv, pe[:, i].copy(), re[:, i].copy())
        return (q, pe, re, *rest)

    def wrist_targets(self, vec, mask, wrists_in_head, source: str) -> np.ndarray:
        """The wrist poses the arms aim at, in the root frame (T, 2, 4, 4).

        A robot's own vector: its head-relative wrists through the head at the nominal posture (the
        exact inverse of `forward`). Human motion with a config ``workspace``: shoulder to shoulder
        (`config.Workspace`) in the heading frame of the human head; without one, head-relative
        with positions scaled by ``arm_scale``.
        """
        rb = self.robot
        ws = rb.config.workspace
        if source == "robot" or ws is None:
            w = wrists_in_head
            if source == "human" and rb.config.arm_scale != 1.0:
                w = w.copy()
                w[..., :3, 3] *= rb.config.arm_scale
            return self.head_root[None, None] @ w
        # the human head's rotation in its gravity-aligned world (its position cancels: the wrists are
        # head-relative); where it is missing, the robot's own head tilt stands in
        d6 = vec[:, layout.HEAD_ROTATION]
        hv = mask[:, layout.HEAD_ROTATION].all(-1)
        hv &= (np.linalg.norm(d6[:, :3], axis=-1) > 1e-6) & (np.linalg.norm(d6[:, 3:], axis=-1) > 1e-6)
        R_head = np.where(
            hv[:, None, None], rot6d_to_matrix(np.where(hv[:, None], d6, _ID6)), self.head_root[:3, :3]
        )
        # heading: the horizontal direction of x + z of the head (x alone degenerates looking down)
        f = R_head[:, :, 0] + R_head[:, :, 2]
        f[:, 2] = 0.0
        n = np.linalg.norm(f, axis=-1, keepdims=True)
        f = np.where(n > 1e-6, f / np.maximum(n, 1e-12), [1.0, 0.0, 0.0])
        up = np.broadcast_to([0.0, 0.0, 1.0], f.shape)
        R_heading = np.stack([f, np.cross(up, f), up], -1)  # columns: forward, left, up
        R = np.swapaxes(R_heading, -1, -2) @ R_head  # head axes in the heading frame
        out = np.zeros_like(wrists_in_head)
        out[..., 3, 3] = 1.0
        for i, s in enumerate(SIDES):
            mirror = np.array([1.0, 1.0 if s == "left" else -1.0, 1.0])
            k = ws.scale or ws.reach * self.arm[s]["reach"] / ws.human_arm
            d = (R @ wrists_in_head[:, i, :3, 3, None])[..., 0] - np.array(ws.human_shoulder) * mirror
            out[:, i, :3, 3] = self.arm[s]["origin"] + k * d + np.asarray(ws.offset) * mirror
            # mirrored through the x-z plane, a rotation (roll, pitch, yaw) becomes (-roll, pitch, -yaw)
            rot = Offset(rpy=tuple(np.array(ws.rotation) * mirror[[1, 0, 1]])).matrix()[:3, :3]
            out[:, i, :3, :3] = R @ wrists_in_head[:, i, :3, :3] @ rot
        return out

    def _result(self, q, pe, re, tip_err, hand_valid, hand_reached, wv):
        rb, o = self.robot, self.opt
        q = rb.apply_mimic(rb.clip(q))
        q = np.where(np.isfinite(q), q, rb.nominal_q)
        q = np.clip(q, rb.lower, rb.upper)
        wrist_reached = ~wv | ((pe < o.reach_position) & (re < o.reach_rotation))
        reached = wrist_reached.all(-1) & hand_reached.all(-1)
        return RetargetResult(
            q=q,
            reached=reached,
            wrist_reached=wrist_reached,
            hand_reached=hand_reached,
            target_valid=np.stack([wv, hand_valid], -1),
            wrist_position_error=pe,
            wrist_rotation_error=re,
            fingertip_error=tip_err,
        )

    def _scale(self, s):
        return self.hand[s]["scale"] if s in self.hand else np.ones(5)

    def _run(self, tg, q_start, q_hold, objective, random_restarts=True, thorough=False):
        rb, o = self.robot, self.opt
        T = q_start.shape[0]
        q = q_start.copy()
        wrist_pe = np.zeros((T, 2))
        wrist_re = np.zeros((T, 2))
        tip_err = np.full((T, 2, 5), np.nan)
        hand_valid = np.zeros((T, 2), dtype=bool)
        hand_reached = np.ones((T, 2), dtype=bool)
        for i, s in enumerate(SIDES):
            wv = tg["wv"][:, i]
            q, pe, re = self._solve_arm(s, q, tg["wrist"][:, i], wv, q_hold, random_restarts, thorough)
            wrist_pe[:, i], wrist_re[:, i] = np.where(wv, pe, 0), np.where(wv, re, 0)
            g = rb.config.hands[s].gripper
            if g is not None:
                ok = tg["gv"][:, i]
                k = rb.hands[s].gripper_q
                val = np.clip(g.to_position(tg["grip"][:, i]), rb.lower[k], rb.upper[k])
                q[:, k] = np.where(ok, val, q_hold[:, k])
                hand_valid[:, i] = ok
                got = g.to_distance(q[:, k])
                hand_reached[:, i] = ~ok | (np.abs(got - tg["grip"][:, i]) < o.reach_fingertip)
                continue
            tv = tg["tv"][:, i]
            q, err = self._solve_hand(s, q, tg["tips"][:, i], tv, objective)
            tip_err[:, i] = err
            hand_valid[:, i] = tv.any(-1)
            mean_err = np.where(tv, err, 0).sum(-1) / np.maximum(tv.sum(-1), 1)
            hand_reached[:, i] = ~hand_valid[:, i] | (mean_err < o.reach_fingertip)
        return q, wrist_pe, wrist_re, tip_err, hand_valid, hand_reached


def _rot_log(R):
    """Axis-angle of rotations (N, 3, 3): trace/skew formula, the robust one near pi."""
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    c = np.clip((R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1) * 0.5, -1.0, 1.0)
    ang = np.arccos(c)
    s2 = _norm(w)  # 2 sin(angle)
    scale = np.where(ang < 1e-6, 0.5 + ang * ang / 12, ang / np.maximum(s2, 1e-300))
    out = w * scale[:, None]
    far = ang > 3.0
    if far.any():
        out[far] = so3_log(R[far])
    return out


def _huber(d, delta: float):
    """Per-vector IRLS row scale sqrt(w) and the summed Huber loss, for distances d (N, K)."""
    if delta <= 0:
        return np.ones_like(d), 0.5 * (d * d).sum(-1)
    big = d > delta
    w = np.where(big, delta / np.maximum(d, 1e-300), 1.0)
    loss = np.where(big, delta * (d - 0.5 * delta), 0.5 * d * d).sum(-1)
    return np.sqrt(w), loss


def _norm(x):
    return np.sqrt((x * x).sum(-1))


def _cross(a, b):
    a, b = np.broadcast_arrays(a, b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(a.shape)
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _mimic_offsets(robot, hand_q) -> np.ndarray:
    off = np.zeros(len(hand_q))
    for r, k in enumerate(hand_q):
        m = np.nonzero(robot.mimic_joint == k)[0]
        if len(m):
            off[r] = robot.mimic_off[m[0]]
    return off
