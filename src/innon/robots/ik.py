"""Batched inverse kinematics and hand retargeting (numpy, all frames at once): `Retargeter`.

The solver is split by concern: `targets` decodes the human-centric vector into wrist poses and
fingertip targets; `arms.Arm` and `hands.Hand` solve one arm or hand over all frames; `objectives`
holds what they minimise (`WristPose`, the vector and DexPilot hand objectives), shared with the
single-frame solver (`single`, Pinocchio, deployment); `branches` repairs IK-branch jumps in
sequences. This module ties them together: warm starts along a sequence, coarse to fine, and the
result with its diagnostics.

Arms: damped least squares on the 6-D wrist error, all frames solved in parallel, with restarts
from the neighbours' solutions and random seeds. Hands: Levenberg-Marquardt over the independent hand
joints, vector objective (wrist->tips) or DexPilot-style (adds thumb->finger vectors, weighted up when
the pair pinches), per-finger scaling for human sources. NaN or masked targets hold the initial
posture; unreachable targets end at the nearest posture found; both are flagged. Joints are never NaN
and never outside the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from innon.space import SIDES, layout

from . import targets as _targets
from .arms import Arm
from .hands import Hand
from .objectives import OBJECTIVES, WristPose
from .targets import Targets


@dataclass(frozen=True)
class IKOptions:
    """Every tolerance, gain and budget of the solvers (`Retargeter(robot, IKOptions(...))`); the defaults
    are those measured in docs/ROBOTS.md. Lengths in m, angles in rad."""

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
    """What `Retargeter.solve` (`Robot.retarget`) returns: the joint positions and, per frame, which
    targets were given and reached, with the errors against them."""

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


class Retargeter:
    """The batched solver of one robot: human-centric vectors (T, 59) -> joint positions (T, nq).

    ``Robot.retarget``/``Robot.inverse`` hold one (``robot.solver``); build your own for other
    `IKOptions`. ``arm[side]`` (`arms.Arm`) and ``hand[side]`` (`hands.Hand`, robots with fingertips
    only) are the chains it solves; ``head_root`` is the head's pose at the nominal posture (root frame),
    through which a robot's own head-relative wrists become wrist targets. One frame goes to the
    single-frame solver (`single.SingleFrame`) unless ``options.single_frame`` is off.
    """

    def __init__(self, robot, options: IKOptions | None = None):
        self.robot = robot
        self.opt = options or IKOptions()
        self._single = None
        tree = robot.tree
        self.qjoint = {int(tree.q_index[j]): j for j in range(1, len(tree.names))}
        fr, _ = robot._fk.run(robot.nominal_q[None])
        self.head_root = fr[0, 0]  # the head at the nominal posture (non-arm joints are held)
        self.task = WristPose(self.opt)  # the arms' objective
        self.arm: dict[str, Arm] = {}
        self.hand: dict[str, Hand] = {}
        for s in SIDES:
            self.arm[s] = Arm(robot, s, self.qjoint, self.task)
            if robot.hands[s].tip_frames:
                self.hand[s] = Hand(robot, s, self.qjoint, self.opt)

    def solve(
        self,
        hc,
        mask=None,
        q_init=None,
        source: str = "robot",
        objective: str | None = None,
        warm_start: bool = True,
    ) -> RetargetResult:
        """hc (T, 59) (+ mask (T, 59)) -> RetargetResult.

        ``source`` 'robot' (the default) takes the vector as this robot's own (robot data, or a policy's
        actions for it): the exact inverse of `Robot.forward`. 'human' puts human motion on the robot:
        the config's workspace mapping of the wrist targets and per-finger scaling of the fingertips.
        ``objective``: the hand objective (`objectives.OBJECTIVES`; default: the config's
        ``hand_objective``). ``q_init`` (nq,) or (T, nq): the initial (and, where a target is missing,
        held) posture; default nominal. ``warm_start``: solve a sequence coarse to fine.
        """
        rb = self.robot
        o = self.opt
        hc = np.asarray(hc, dtype=np.float64)
        if hc.ndim == 1:
            hc = hc[None]
        if hc.ndim != 2 or hc.shape[1] != layout.DIM:
            raise ValueError(f"{rb.name}: hc must be (T, {layout.DIM}), got {hc.shape}")
        T = hc.shape[0]
        tg = _targets.decode(self, hc, mask, source)
        objective = objective or rb.config.hand_objective
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be {' or '.join(map(repr, OBJECTIVES))}, got {objective!r}")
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
        wv = tg.wrist_valid
        # a sequence (consecutive wrist targets close) gets the coarse-to-fine warm start, random
        # restarts at its coarsest level only (they pick the branch; finer levels follow it);
        # unrelated frames are solved independently, each with random restarts
        sequence = False
        if T >= 2:
            wp = tg.wrist[:, :, :3, 3]
            ok = wv[1:] & wv[:-1]
            if ok.any():
                sequence = bool(np.median(np.linalg.norm(np.diff(wp, axis=0), axis=-1)[ok]) < o.sequence_step)
        if T == 1 and o.single_frame:
            if self._single is None:
                from .single import SingleFrame

                self._single = SingleFrame(self)
            out = self._single.solve(tg, q0, objective)
            if out is not None:
                return self._result(*out, wv)
        strides = self._strides(T) if warm_start and sequence else []
        q_start = self._coarse_to_fine(tg, q0, objective, strides) if strides else q0
        out = self._run(tg, q_start, q_start, objective, random_restarts=not strides, thorough=not sequence)
        if sequence and source in o.branch_repair and T >= 3:
            out = self._repair_branches(tg, *out)
        return self._result(*out, wv)

    def _strides(self, T: int) -> list[int]:
        """Warm-start levels: every 8th, 64th, 512th, ... frame, as many as leave >= 8 frames."""
        o = self.opt
        strides, st_ = [], 1
        while o.coarse_stride > 1 and T / (st_ * o.coarse_stride) >= 8:
            st_ *= o.coarse_stride
            strides.append(st_)
        return strides

    def _coarse_to_fine(self, tg: Targets, q0, objective, strides):
        """Solve every 512th, 64th, 8th frame, coarsest first, each level started (and held, where a
        target is missing) from the joint-space interpolation of the level above, so that neighbouring
        frames stay on the same IK branch -> the interpolated start (T, nq) of all frames."""
        T = len(tg)
        prev_idx, prev_q = None, None
        for k, stride in enumerate(strides[::-1]):
            ci = np.unique(np.r_[np.arange(0, T, stride), T - 1])
            qs = q0[ci] if prev_idx is None else self._interp(ci, prev_idx, prev_q)
            prev_q = self._run(tg.take(ci), qs, qs if k else q0[ci], objective, random_restarts=k == 0)[0]
            prev_idx = ci
        return self._interp(np.arange(T), prev_idx, prev_q)

    def _interp(self, t, ti, qi):
        rb = self.robot
        return rb.apply_mimic(rb.clip(np.stack([np.interp(t, ti, qi[:, j]) for j in range(rb.nq)], 1)))

    def _repair_branches(self, tg: Targets, q, pe, re, *rest):
        """Where an arm's solution jumps between frames, re-solve around the jump (`branches.py`)."""
        from .branches import BranchRepair

        rep = BranchRepair(self)
        pe, re = pe.copy(), re.copy()
        for i, s in enumerate(SIDES):
            wv = tg.wrist_valid[:, i]
            q, pe[:, i], re[:, i] = rep.run(s, q, tg.wrist[:, i], wv, pe[:, i].copy(), re[:, i].copy())
        return (q, pe, re, *rest)

    def wrist_targets(self, vec, mask, wrists_in_head, source: str) -> np.ndarray:
        """The wrist poses the arms aim at, in the root frame (T, 2, 4, 4) (`targets.wrist_targets`)."""
        return _targets.wrist_targets(self, vec, mask, wrists_in_head, source)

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
        return self.hand[s].scale if s in self.hand else np.ones(5)

    def _gripper(self, s: str, q, grip, ok, q_hold):
        """Gripper side ``s`` of q (..., nq) set from openings grip (...,) where ok, else held at q_hold;
        -> whether each opening was reached."""
        rb = self.robot
        g = rb.config.hands[s].gripper
        k = rb.hands[s].gripper_q
        val = np.clip(g.to_position(grip), rb.lower[k], rb.upper[k])
        q[..., k] = np.where(ok, val, q_hold[..., k])
        return ~ok | (np.abs(g.to_distance(q[..., k]) - grip) < self.opt.reach_fingertip)

    def _run(self, tg: Targets, q_start, q_hold, objective, random_restarts=True, thorough=False):
        rb, o = self.robot, self.opt
        T = q_start.shape[0]
        q = q_start.copy()
        wrist_pe = np.zeros((T, 2))
        wrist_re = np.zeros((T, 2))
        tip_err = np.full((T, 2, 5), np.nan)
        hand_valid = np.zeros((T, 2), dtype=bool)
        hand_reached = np.ones((T, 2), dtype=bool)
        for i, s in enumerate(SIDES):
            wv = tg.wrist_valid[:, i]
            q, pe, re = self.arm[s].solve(q, tg.wrist[:, i], wv, q_hold, random_restarts, thorough)
            wrist_pe[:, i], wrist_re[:, i] = np.where(wv, pe, 0), np.where(wv, re, 0)
            if rb.config.hands[s].gripper is not None:
                ok = tg.grip_valid[:, i]
                hand_reached[:, i] = self._gripper(s, q, tg.grip[:, i], ok, q_hold)
                hand_valid[:, i] = ok
                continue
            tv = tg.tips_valid[:, i]
            q, err = self.hand[s].solve(q, tg.tips[:, i], tv, objective)
            tip_err[:, i] = err
            hand_valid[:, i] = tv.any(-1)
            mean_err = np.where(tv, err, 0).sum(-1) / np.maximum(tv.sum(-1), 1)
            hand_reached[:, i] = ~hand_valid[:, i] | (mean_err < o.reach_fingertip)
        return q, wrist_pe, wrist_re, tip_err, hand_valid, hand_reached
