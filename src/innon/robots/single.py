"""Single-frame retargeting for deployment: the batched solver's objectives, one frame, in Pinocchio.

The batched solver (`ik.Retargeter`) evaluates numpy arrays over all frames; for one frame its
cost is numpy's per-call overhead (~2,000 calls). Here one Pinocchio call per iteration
(`computeJointJacobians`, C++) gives every frame pose and Jacobian, and the two arms and two hands
iterate in lockstep (a hand's tips in its canonical wrist frame do not depend on the arm, and the
wrist does not depend on the hand joints). The objectives and steps are the batched solver's own
(`objectives`: `WristPose`, the vector / DexPilot hand objectives); what differs is the kinematics
(Pinocchio's frame placements and spatial Jacobians) and the bookkeeping of one frame: undo of a
worsening step, the quarter-step retry of a hand, stopping each chain on its own. A frame whose arm
does not converge toward a reachable target is handed back (returns None) to the batched solver,
which adds restarts; tests check both agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from innon.space import SIDES

from .objectives import OBJECTIVES, HandObjective, norm


@dataclass
class _Chain:
    """One arm or hand being iterated: its (independent) joints, limits, best posture and cost."""

    side: str
    i: int  # 0 left, 1 right
    idx: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    last: np.ndarray
    prev: float = np.inf
    on: bool = True


@dataclass
class _ArmChain(_Chain):
    target: np.ndarray = field(default=None)  # (4, 4) root frame


@dataclass
class _HandChain(_Chain):
    objective: HandObjective = field(default=None)
    ref: np.ndarray = field(default=None)
    scale: float = 1.0  # step scale: a worsening step is retried at a quarter of it


class SingleFrame:
    def __init__(self, solver):
        import pinocchio as pin

        self.pin = pin
        self.s = solver
        self.task = solver.task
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

    def _chain(self, cls, s, i, idx, q, **kw):
        return cls(s, i, idx, self.lo[idx], self.hi[idx], q[idx].copy(), **kw)

    def solve(self, tg, q0, objective):
        """tg: the batched solver's `targets.Targets` for one frame; q0 (1, nq). -> (q, pe, re, tip_err,
        hand_valid, hand_reached) like `Retargeter._run`, or None to fall back to the batched path."""
        pin, sv, o, rb = self.pin, self.s, self.s.opt, self.s.robot
        oMf = self.data.oMf
        q = q0[0].copy()
        arms, hands = [], []
        for i, s in enumerate(SIDES):
            if tg.wrist_valid[0, i]:
                arms.append(self._chain(_ArmChain, s, i, sv.arm[s].q, q, target=tg.wrist[0, i]))
            if s in sv.hand and tg.tips_valid[0, i].any():
                obj = OBJECTIVES[objective](tg.tips[0, i], tg.tips_valid[0, i], o)
                indep = sv.hand[s].indep
                hands.append(self._chain(_HandChain, s, i, indep, q, objective=obj, ref=q[indep].copy()))
        it = 0
        while any(c.on for c in arms + hands):
            if it >= max(o.iterations, o.hand_iterations):
                break
            self._update(q)
            for chains, iters, step in (
                (arms, o.iterations, self._arm_step),
                (hands, o.hand_iterations, self._hand_step),
            ):
                for c in chains:
                    if c.on and it >= iters:
                        c.on = False
                    elif c.on:
                        step(c, q, oMf)
            it += 1
        q = rb.apply_mimic(np.clip(q, rb.lower, rb.upper)[None])
        # diagnostics from the final posture (exact, one more FK)
        pin.framesForwardKinematics(self.model, self.data, q[0])
        pe, re = np.zeros((1, 2)), np.zeros((1, 2))
        tip_err = np.full((1, 2, 5), np.nan)
        hand_valid = np.zeros((1, 2), dtype=bool)
        hand_reached = np.ones((1, 2), dtype=bool)
        for a in arms:
            M = oMf[self.fid[a.side]]
            T = a.target
            pe[0, a.i] = np.linalg.norm(T[:3, 3] - M.translation)
            re[0, a.i] = np.linalg.norm(pin.log3(T[:3, :3] @ M.rotation.T))
            arm = sv.arm[a.side]
            near = np.linalg.norm(T[:3, 3] - arm.origin) <= arm.reach
            if near and (pe[0, a.i] > o.tol_position * 5 or re[0, a.i] > o.tol_rotation * 5):
                return None  # the batched path's restarts may find a better branch
        for h in hands:
            tv = tg.tips_valid[0, h.i]
            err = norm(self._tips(h.side, oMf)[0] - h.objective.target)
            tip_err[0, h.i] = np.where(tv, err, np.nan)
            hand_valid[0, h.i] = True
            hand_reached[0, h.i] = err[tv].mean() < o.reach_fingertip
        for i, s in enumerate(SIDES):
            if rb.config.hands[s].gripper is not None:
                ok = tg.grip_valid[0, i]
                hand_reached[0, i] = sv._gripper(s, q[0], tg.grip[0, i], ok, q0[0])
                hand_valid[0, i] = ok
        return q, pe, re, tip_err, hand_valid, hand_reached

    # -- one arm step (`arms.Arm.iterate`, one frame) -------------------------------------------
    def _arm_step(self, a: _ArmChain, q, oMf):
        task = self.task
        M = oMf[self.fid[a.side]]
        T = a.target
        idx = a.idx
        ep = T[:3, 3] - M.translation
        er = self.pin.log3(T[:3, :3] @ M.rotation.T)
        pe, re = norm(ep), norm(er)
        cost = task.cost(pe, re)
        if cost > a.prev:  # worse: undo, keep the best posture found
            q[idx] = a.last
            a.on = False
            return
        done = task.converged(pe, re) or cost > 0.999 * a.prev
        a.prev = cost
        if done:
            a.on = False
            return
        # world Jacobian columns (spatial, at the world origin) moved to the wrist origin
        Jw = self.data.J[:, idx]
        J = task.jacobian(Jw[:3] - (M.translation @ _SKEW).reshape(3, 3) @ Jw[3:], Jw[3:], axis=0)
        qa = q[idx]
        qn = task.step(J, task.residual(ep, er), qa, self.s.robot.nominal_q[idx], a.lo, a.hi)
        a.last = qa.copy()
        q[idx] = qn
        if np.abs(qn - qa).max() <= 1e-7:
            a.on = False

    # -- one hand step (`hands.Hand.solve`, one frame) ------------------------------------------
    def _tips(self, s, oMf):
        """Tips in the canonical wrist frame (5, 3) and in the world (5, 3)."""
        W = oMf[self.fid[s]]
        P = np.array([oMf[f].translation for f in self.fid[s, "tips"]])
        return (P - W.translation) @ W.rotation, P

    def _hand_step(self, h: _HandChain, q, oMf):
        o = self.s.opt
        H = self.s.hand[h.side]
        tips, P = self._tips(h.side, oMf)
        cost, terms = h.objective.evaluate(tips)
        qi = q[h.idx]
        if cost > h.prev:
            H.set_q(q, h.last)
            h.scale *= 0.25
            if h.scale <= 1.0 / 64:
                h.on = False
            return
        if o.hand_progress > 0 and cost > (1 - o.hand_progress) * h.prev:
            h.on = False  # no real progress (as the batched solver)
            return
        h.prev = cost
        h.last = qi.copy()
        # tip Jacobians in the canonical wrist frame, hand columns, mimic joints folded in
        # (spatial world columns moved to each tip; only a tip's own finger joints move it)
        Jh = self.data.J[:, H.q]
        lin = (Jh[:3] - (P @ _SKEW).reshape(-1, 3, 3) @ Jh[3:]) * H.anc[:, None, :]
        Jt = (oMf[self.fid[h.side]].rotation.T @ lin) @ H.S  # (5, 3, k)
        rr, JJ = h.objective.linearise(terms, Jt)
        qn = h.objective.step(JJ, rr, qi, h.ref, h.scale, h.lo, h.hi)
        H.set_q(q, qn)
        if np.abs(qn - qi).max() <= 2e-5:
            h.on = False


# p @ _SKEW reshaped (3, 3) is the cross-product matrix of p: v + w x p = v - [p]x w
_SKEW = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _SKEW[_k, _i, _j], _SKEW[_k, _j, _i] = -1.0, 1.0
_SKEW = _SKEW.reshape(3, 9)
