"""One hand of the batched solver: its fingertips onto targets, all frames at once (numpy).

Levenberg-Marquardt over the hand's independent joints (mimic joints folded into the Jacobian) on a
hand objective (`objectives.OBJECTIVES`: vector or DexPilot), with the fingertips in the canonical
wrist frame, so a hand does not depend on its arm. A step that makes a frame worse is undone and
retried at a quarter of its size; a frame stops once its steps no longer lower its loss.
"""

from __future__ import annotations

import numpy as np

from innon.space import FINGERS

from .kinematics import Plan, cross, joint_axes
from .objectives import OBJECTIVES, norm


class Hand:
    """The joints of one hand with fingertips (``groups.<side>_hand``) and the solver over them.

    ``q``: the hand's q indices; ``indep``: those optimised (non-mimic); ``S`` (len(q), len(indep)):
    q[hand] = S q[indep] + ``moff`` (mimic joints folded in); ``plan``: FK of the five tips relative to
    the wrist joint; ``anc`` (5, len(q)): does joint r move tip f; ``Wc``: wrist joint -> canonical
    wrist frame; ``scale`` (5,): the config's per-finger scales for human sources.
    """

    def __init__(self, robot, side: str, qjoint: dict[int, int], options):
        tree, cfg, h = robot.tree, robot.config, robot.hands[side]
        self.robot, self.side, self.opt = robot, side, options
        self.q = hand_q = robot.groups[f"{side}_hand"]
        self.indep = h.independent
        S = np.zeros((len(hand_q), len(self.indep)))
        col = {int(k): i for i, k in enumerate(self.indep)}
        self.moff = np.zeros(len(hand_q))
        for r, k in enumerate(hand_q):
            if int(k) in col:
                S[r, col[int(k)]] = 1.0
                continue
            m = np.nonzero(robot.mimic_joint == k)[0]
            src = int(robot.mimic_source[m[0]])
            if src not in col:
                raise ValueError(
                    f"{cfg.source}: mimic joint '{robot.joint_names[k]}' follows "
                    f"'{robot.joint_names[src]}', which is not in groups.{side}_hand"
                )
            S[r, col[src]] = robot.mimic_mult[m[0]]
            self.moff[r] = robot.mimic_off[m[0]]
        self.S = S
        jj = [qjoint[int(k)] for k in hand_q]
        self.plan = Plan(tree, h.tip_frames, h.wrist_joint, jj, model=robot.model)
        self.anc = np.zeros((5, len(hand_q)))
        for f, (tj, _) in enumerate(h.tip_frames):
            path = set(tree.ancestors(tj, h.wrist_joint))
            self.anc[f] = [j in path for j in jj]
        self.axes = tree.axis[jj]
        self.prism = tree.prismatic[jj]
        self.Wc = np.linalg.inv(h.wrist_in_joint)
        self._RcT_inv = np.linalg.inv(self.Wc[:3, :3]).T
        self.scale = np.array([cfg.hands[side].scale[f] for f in FINGERS])

    def set_q(self, q, qi, rows=None):
        """Write the independent joints qi (..., k) and the mimic joints they drive into q (nq,), or into
        the frames ``rows`` of q (T, nq)."""
        at = ... if rows is None else rows[:, None]
        q[at, self.indep] = qi
        q[at, self.q] = qi @ self.S.T + self.moff

    def fk(self, qf):
        """qf (N, nq) -> tips (N, 5, 3) in the canonical wrist frame, joint poses (wrist joint frame)."""
        fr, js = self.plan.run(qf)
        Wc = self.Wc
        tips = fr[:, :, :3, 3] @ Wc[:3, :3].T + Wc[:3, 3]
        return tips, js

    def tip_jacobian(self, tips, js):
        """Tips (N, 5, 3) and joint poses -> their Jacobian (N, 5, 3, k) in the independent joints,
        canonical wrist frame (only a tip's own finger joints move it)."""
        Rc = self.Wc[:3, :3]
        a, org = joint_axes(js, self.axes)  # in the wrist joint frame
        tips_j = (tips - self.Wc[:3, 3]) @ self._RcT_inv  # canonical -> wrist joint frame
        lin = cross(a[:, None], tips_j[:, :, None] - org[:, None])  # (N, 5, n, 3)
        if self.prism.any():
            lin = np.where(self.prism[None, None, :, None], a[:, None], lin)
        lin = lin * self.anc[None, :, :, None]
        # to the canonical frame, then fold the mimic joints into the independent ones
        return (lin @ Rc.T).transpose(0, 1, 3, 2) @ self.S

    def solve(self, q, target, tip_valid, objective: str):
        """The hand's joints of q (T, nq) onto fingertip targets (T, 5, 3) where ``tip_valid`` (T, 5).

        -> q, fingertip errors (T, 5) m (NaN where no target; the tips of the last evaluated posture).
        """
        o = self.opt
        indep = self.indep
        lo, hi = self.robot.lower[indep], self.robot.upper[indep]
        obj = OBJECTIVES[objective](target, tip_valid, o)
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
            tips, js = self.fk(qa)
            cost, terms = obj.evaluate(tips, act)
            rr, JJ = obj.linearise(terms, self.tip_jacobian(tips, js))
            qi = qa[:, indep]
            worse = cost > prev_cost[act]
            tips_all[act[~worse]] = tips[~worse]
            dirty[act] = False
            if worse.any():
                # a step that made it worse: back to the best posture, retried next iteration with a
                # quarter of the step (from there), given up once the step has shrunk 64-fold
                back = act[worse]
                self.set_q(q, last_qi[back], back)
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
            qn = obj.step(JJ, rr, qi, ref[act], step_scale[act], lo, hi)
            self.set_q(q, qn, act)
            # converged: the (clamped) step no longer moves any joint noticeably (the tips stored for
            # the diagnostics are then those before this last step: micrometres apart)
            moved = np.abs(qn - qi).max(-1) > 2e-5
            dirty[act] = moved
            act = np.concatenate([act[moved], retry])
        if dirty.any():
            d = np.nonzero(dirty)[0]
            tips_all[d] = self.fk(q[d])[0]
        err = norm(tips_all - target)
        return q, np.where(tip_valid, err, np.nan)
