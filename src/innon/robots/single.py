"""Single-frame retargeting for deployment: the batched solver's objectives, one frame, in Pinocchio.

The batched solver (`ik.Retargeter`) evaluates numpy arrays over all frames; for one frame its
cost is numpy's per-call overhead (~2,000 calls). Here one Pinocchio call per iteration
(`computeJointJacobians`, C++) gives every frame pose and Jacobian, and the two arms and two hands
iterate in lockstep (a hand's tips in its canonical wrist frame do not depend on the arm, and the
wrist does not depend on the hand joints). The steps are the batched solver's, term for term:
arms damped least squares with error-growing damping, a null-space pull toward the nominal
posture, ±max_step, limits by clamping and an active set, undo of a worsening step; hands
Levenberg-Marquardt on the (Huber-IRLS) vector or DexPilot objective with mimic joints folded
in and the quarter-step retry. A frame whose arm does not converge toward a reachable target is
handed back (returns None) to the batched solver, which adds restarts; tests check both agree.
"""

from __future__ import annotations

import numpy as np

from innon.space import SIDES


class SingleFrame:
    def __init__(self, solver):
        import pinocchio as pin

        self.pin = pin
        self.s = solver
        rb = solver.robot
        m = pin.Model(rb.model)
        self.fid = {}
        for s in SIDES:
            h = rb.hands[s]
            self.fid[s] = m.addFrame(
                pin.Frame(
                    f"_innon_{s}_wrist", h.wrist_joint, pin.SE3(h.wrist_in_joint), pin.FrameType.OP_FRAME
                )
            )
            self.fid[s, "tips"] = [
                m.addFrame(pin.Frame(f"_innon_{s}_tip{f}", j, pin.SE3(P), pin.FrameType.OP_FRAME))
                for f, (j, P) in enumerate(h.tip_frames)
            ]
        self.model, self.data = m, m.createData()
        self.lo, self.hi = rb.lower, rb.upper

    def _update(self, q):
        pin = self.pin
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)

    def solve(self, tg, q0, objective):
        """tg: the batched solver's target dict for one frame; q0 (1, nq). -> (q, pe, re, tip_err,
        hand_valid, hand_reached) like `Retargeter._run`, or None to fall back to the batched path."""
        pin, sv, o, rb = self.pin, self.s, self.s.opt, self.s.robot
        oMf = self.data.oMf
        q = q0[0].copy()
        wr = o.rotation_weight
        eye6 = np.eye(6)
        arms, hands = [], []
        for i, s in enumerate(SIDES):
            if tg["wv"][0, i]:
                idx = sv.arm[s]["q"]
                arms.append(
                    {
                        "i": i,
                        "s": s,
                        "idx": idx,
                        "T": tg["wrist"][0, i],
                        "lo": self.lo[idx],
                        "hi": self.hi[idx],
                        "nom": rb.nominal_q[idx],
                        "eyen": np.eye(len(idx)),
                        "prev": np.inf,
                        "last": q[idx].copy(),
                        "on": True,
                    }
                )
            if s in sv.hand and tg["tv"][0, i].any():
                H = sv.hand[s]
                tv = tg["tv"][0, i]
                w = tv.astype(np.float64)
                tgt = tg["tips"][0, i]
                d = {
                    "i": i,
                    "s": s,
                    "H": H,
                    "w": w,
                    "tgt": tgt,
                    "lo": self.lo[H["indep"]],
                    "hi": self.hi[H["indep"]],
                    "ref": q[H["indep"]].copy(),
                    "last": q[H["indep"]].copy(),
                    "prev": np.inf,
                    "scale": 1.0,
                    "on": True,
                    "eyek": np.eye(len(H["indep"])),
                }
                if objective == "dexpilot":
                    dv = tgt[1:] - tgt[:1]
                    d["dv"] = dv
                    d["wp"] = o.pair_weight * (1.0 + 3.0 * (_norm(dv) < o.pinch_distance)) * (w[1:] * w[:1])
                hands.append(d)
        it = 0
        while any(a["on"] for a in arms) or any(h["on"] for h in hands):
            if it >= max(o.iterations, o.hand_iterations):
                break
            self._update(q)
            for a in arms:
                if not a["on"]:
                    continue
                if it >= o.iterations:
                    a["on"] = False
                    continue
                self._arm_step(a, q, oMf, wr, eye6)
            for h in hands:
                if not h["on"]:
                    continue
                if it >= o.hand_iterations:
                    h["on"] = False
                    continue
                self._hand_step(h, q, oMf)
            it += 1
        q = rb.apply_mimic(np.clip(q, rb.lower, rb.upper)[None])
        # diagnostics from the final posture (exact, one more FK)
        pin.framesForwardKinematics(self.model, self.data, q[0])
        pe, re = np.zeros((1, 2)), np.zeros((1, 2))
        tip_err = np.full((1, 2, 5), np.nan)
        hand_valid = np.zeros((1, 2), dtype=bool)
        hand_reached = np.ones((1, 2), dtype=bool)
        for a in arms:
            M = oMf[self.fid[a["s"]]]
            T = a["T"]
            pe[0, a["i"]] = np.linalg.norm(T[:3, 3] - M.translation)
            re[0, a["i"]] = np.linalg.norm(pin.log3(T[:3, :3] @ M.rotation.T))
            near = np.linalg.norm(T[:3, 3] - sv.arm[a["s"]]["origin"]) <= sv.arm[a["s"]]["reach"]
            if near and (pe[0, a["i"]] > o.tol_position * 5 or re[0, a["i"]] > o.tol_rotation * 5):
                return None  # the batched path's restarts may find a better branch
        for h in hands:
            i = h["i"]
            tips = self._tips(h, oMf)
            tv = tg["tv"][0, i]
            err = _norm(tips - h["tgt"])
            tip_err[0, i] = np.where(tv, err, np.nan)
            hand_valid[0, i] = True
            hand_reached[0, i] = err[tv].mean() < o.reach_fingertip
        for i, s in enumerate(SIDES):
            g = rb.config.hands[s].gripper
            if g is None:
                continue
            k = rb.hands[s].gripper_q
            ok = tg["gv"][0, i]
            val = np.clip(g.to_position(tg["grip"][0, i]), rb.lower[k], rb.upper[k])
            q[0, k] = val if ok else q0[0, k]
            hand_valid[0, i] = ok
            hand_reached[0, i] = (not ok) or abs(
                g.to_distance(q[0, k]) - tg["grip"][0, i]
            ) < o.reach_fingertip
        return q, pe, re, tip_err, hand_valid, hand_reached

    # -- one arm step (the batched `_arm_iterate`, one frame) ------------------------------------
    def _arm_step(self, a, q, oMf, wr, eye6):
        o = self.s.opt
        M = oMf[self.fid[a["s"]]]
        T = a["T"]
        idx = a["idx"]
        ep = T[:3, 3] - M.translation
        er = self.pin.log3(T[:3, :3] @ M.rotation.T)
        pe, re = np.sqrt(ep @ ep), np.sqrt(er @ er)
        cost = pe + wr * re
        if cost > a["prev"]:  # worse: undo, keep the best posture found
            q[idx] = a["last"]
            a["on"] = False
            return
        done = (pe < o.tol_position and re < o.tol_rotation) or cost > 0.999 * a["prev"]
        a["prev"] = cost
        if done:
            a["on"] = False
            return
        # world Jacobian columns (spatial, at the world origin) moved to the wrist origin
        Jw = self.data.J[:, idx]
        J = np.empty((6, len(idx)))
        J[:3] = Jw[:3] - (M.translation @ _SKEW).reshape(3, 3) @ Jw[3:]
        J[3:] = wr * Jw[3:]
        e = np.concatenate([ep, wr * er])
        lam = o.damping + o.error_damping * np.sqrt(e @ e)
        qa = q[idx]
        at_lo, at_hi = qa <= a["lo"] + 1e-9, qa >= a["hi"] - 1e-9
        for _pass in range(2):
            Jpinv = J.T @ np.linalg.inv(J @ J.T + lam * eye6)
            N = a["eyen"] - Jpinv @ J
            dq = Jpinv @ e + o.posture_gain * (N @ (a["nom"] - qa))
            blocked = (at_lo & (dq < 0)) | (at_hi & (dq > 0))
            if _pass or not blocked.any():
                break
            J = J * ~blocked
        m = np.abs(dq).max()
        dq = dq * min(1.0, o.max_step / max(m, 1e-12))
        qn = np.minimum(np.maximum(qa + dq, a["lo"]), a["hi"])
        a["last"] = qa.copy()
        q[idx] = qn
        if np.abs(qn - qa).max() <= 1e-7:
            a["on"] = False

    # -- one hand step (the batched `_solve_hand`, one frame) ------------------------------------
    def _tips(self, h, oMf):
        W = oMf[self.fid[h["s"]]]
        R, p = W.rotation, W.translation
        h["P"] = P = np.array([oMf[f].translation for f in self.fid[h["s"], "tips"]])
        return (P - p) @ R

    def _hand_step(self, h, q, oMf):
        o = self.s.opt
        H = h["H"]
        indep, hand_q, S = H["indep"], H["q"], H["S"]
        W = oMf[self.fid[h["s"]]]
        R = W.rotation
        tips = self._tips(h, oMf)
        w = h["w"]
        r = (tips - h["tgt"]) * w[:, None]
        hw, cost = _huber(_norm(r), o.huber_delta)
        pairs = "dv" in h
        if pairs:
            wp = h["wp"]
            rp = ((tips[1:] - tips[:1]) - h["dv"]) * wp[:, None]
            hp, cp = _huber(_norm(rp), o.huber_delta)
            cost += cp
        qi = q[indep]
        if cost > h["prev"]:
            q[indep] = h["last"]
            q[hand_q] = h["last"] @ S.T + H["moff"]
            h["scale"] *= 0.25
            if h["scale"] <= 1.0 / 64:
                h["on"] = False
            return
        if o.hand_progress > 0 and cost > (1 - o.hand_progress) * h["prev"]:
            h["on"] = False  # no real progress (as the batched solver)
            return
        h["prev"] = cost
        h["last"] = qi.copy()
        # tip Jacobians in the canonical wrist frame, hand columns, mimic joints folded in
        # (spatial world columns moved to each tip; only a tip's own finger joints move it)
        Jh = self.data.J[:, hand_q]
        lin = (Jh[:3] - (h["P"] @ _SKEW).reshape(-1, 3, 3) @ Jh[3:]) * H["anc"][:, None, :]
        Jt = (R.T @ lin) @ S  # (5, 3, k)
        rows = [(r * hw[:, None]).ravel()]
        Js = [(Jt * (w * hw)[:, None, None]).reshape(15, -1)]
        if pairs:
            rows.append((rp * hp[:, None]).ravel())
            Js.append(((Jt[1:] - Jt[:1]) * (wp * hp)[:, None, None]).reshape(12, -1))
        rr = np.concatenate(rows)
        JJ = np.concatenate(Js)
        for _pass in range(2 if o.hand_active_set else 1):
            A = JJ.T @ JJ + (o.damping + o.hand_regularization) * h["eyek"]
            b = -(JJ.T @ rr) + o.hand_regularization * (h["ref"] - qi)
            dq = np.linalg.solve(A, b) * h["scale"]
            blocked = ((qi <= h["lo"] + 1e-9) & (dq < 0)) | ((qi >= h["hi"] - 1e-9) & (dq > 0))
            if _pass or not blocked.any():
                break
            JJ = JJ * ~blocked
        m = np.abs(dq).max()
        dq = dq * min(1.0, o.max_step / max(m, 1e-12))
        qn = np.minimum(np.maximum(qi + dq, h["lo"]), h["hi"])
        q[indep] = qn
        q[hand_q] = qn @ S.T + H["moff"]
        if np.abs(qn - qi).max() <= 2e-5:
            h["on"] = False


# p @ _SKEW reshaped (3, 3) is the cross-product matrix of p: v + w x p = v - [p]x w
_SKEW = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _SKEW[_k, _i, _j], _SKEW[_k, _j, _i] = -1.0, 1.0
_SKEW = _SKEW.reshape(3, 9)


def _huber(d, delta: float):
    if delta <= 0:
        return np.ones_like(d), 0.5 * (d @ d)
    big = d > delta
    w = np.where(big, delta / np.maximum(d, 1e-300), 1.0)
    loss = np.where(big, delta * (d - 0.5 * delta), 0.5 * d * d).sum()
    return np.sqrt(w), loss


def _norm(x):
    return np.sqrt((x * x).sum(-1))
