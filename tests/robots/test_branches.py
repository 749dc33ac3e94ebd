"""Branch repair (`innon.robots.branches`): robot actions along a smooth joint path come back smooth.

Issue 11 item 2: FK of a smooth joint path solved back with the default inverse jumped between
IK branches (H1 up to 1.4 rad, GR1-T1 3.5 rad in one frame). The largest per-frame arm step must
stay within 2x that of the true path + 0.02 rad, wrists exact.
"""

import numpy as np
import pytest

from innon.robots.branches import BranchRepair, euler_flips, flip_seeds, jumps
from innon.robots.ik import IKOptions, Retargeter

from .conftest import get_robot


def arm_steps(r, q):
    arm = np.r_[r.groups["left_arm"], r.groups["right_arm"]]
    return np.abs(np.diff(q[:, arm], axis=0)).max(-1)


# (robot, per-frame step, seed): seed 0 at 0.06 rad per frame for every official robot (not picked:
# GR1-T1's failed with the tracks alone, 0.81 rad), and paths on which the solver without the repair
# jumps (H1, GR1-T1)
CASES = [
    ("g1_inspire", 0.06, 0),
    ("h1_inspire", 0.06, 0),
    ("gr1t1_fourier", 0.06, 0),
    ("h1_inspire", 0.03, 2),
    ("gr1t1_fourier", 0.03, 2),
]


def test_smooth_q_path_stays_in_limits_and_under_its_step(humanoid):
    q = humanoid.smooth_q_path(200, 0.03, seed=3)
    assert q.shape == (200, humanoid.nq)
    assert (q >= humanoid.lower - 1e-9).all() and (q <= humanoid.upper + 1e-9).all()
    assert arm_steps(humanoid, q).max() <= 0.03 + 1e-9
    np.testing.assert_array_equal(q, humanoid.smooth_q_path(200, 0.03, seed=3))


@pytest.mark.parametrize("name,max_step,seed", CASES)
def test_smooth_joint_path_comes_back_without_branch_jumps(robots_dir, name, max_step, seed):
    r = get_robot(name, robots_dir)
    q_true = r.smooth_q_path(150, max_step, seed)
    hc, mask = r.forward(q_true)
    res = r.retarget(hc, mask)  # the default: a robot's own actions, the exact inverse
    true_step = arm_steps(r, q_true).max()
    got = arm_steps(r, res.q).max()
    print(f"{name} {max_step} seed {seed}: largest arm step {got:.3f} rad, true {true_step:.3f}")
    assert got <= 2 * true_step + 0.02, (name, got, true_step)
    # wrists still exact
    assert res.wrist_position_error.max() <= 2e-3
    assert np.degrees(res.wrist_rotation_error.max()) <= 1.0


def test_smooth_solution_pays_nothing(humanoid):
    """Where the fast solution does not jump, the repair leaves it bit for bit (and costs no solve)."""
    r = humanoid
    q_true = r.smooth_q_path(120, 0.03, 0)
    hc, mask = r.forward(q_true)
    a = r.retarget(hc, mask)
    b = Retargeter(r, IKOptions(branch_repair=())).solve(hc, mask)
    np.testing.assert_array_equal(a.q, b.q)
    idx = r.groups["left_arm"]
    W = r.solver.head_root @ r.frames(q_true)[2][:, 0]  # wrist targets in the root frame
    assert not jumps(b.q[:, idx], W, np.ones(120, dtype=bool), r.solver.opt).any()


def test_jump_detector_flags_steps_the_wrist_motion_does_not_explain(humanoid):
    r = humanoid
    q = r.smooth_q_path(60, 0.03, 1)
    idx = r.groups["right_arm"]
    W = r.solver.head_root @ r.frames(q)[2][:, 1]
    opt = r.solver.opt
    valid = np.ones(60, dtype=bool)
    assert not jumps(q[:, idx], W, valid, opt).any()  # the true path: joints move as the wrist does
    qj = q[:, idx].copy()
    qj[30:, 2] += 0.3  # another solution from frame 30 on: the wrist target did not jump
    found = jumps(qj, W, valid, opt)
    assert found[29] and found.sum() == 1
    valid[30] = False  # a missing target is no jump
    assert not jumps(qj, W, valid, opt).any()


def test_euler_flips_reach_the_other_elbow_branch(robots_dir):
    """GR1-T1's shoulder yaw / elbow pitch / wrist yaw (z-y-z): the flip is a seed on the other elbow
    branch, which the solver makes exact: the same wrist pose, the elbow bent the other way."""
    r = get_robot("gr1t1_fourier", robots_dir)
    sv = r.solver
    A = sv.arm["left"]
    idx = A.q
    _, js = A.plan.run(np.zeros((1, r.nq)))
    flips = euler_flips((js[0, :, :3, :3] @ A.axes[..., None])[..., 0])
    assert (2, "zyz") in flips  # shoulder yaw, elbow pitch, wrist yaw
    q = r.smooth_q_path(40, 0.03, 0)
    W = r.frames(q)[2][:, 0]
    seeds = flip_seeds(q[:, idx], [(2, "zyz")], r.lower[idx], r.upper[idx])
    assert seeds.shape == (2, 40, len(idx))
    assert (seeds >= r.lower[idx]).all() and (seeds <= r.upper[idx]).all()
    qf = q.copy()
    qf[:, idx] = seeds[1]
    qf, pe, re = sv.arm["left"].iterate(qf, W, 60, lambda qa: qa)
    ok = pe + sv.opt.rotation_weight * re < 1e-3
    assert ok.mean() > 0.5  # where the flipped posture is in the limits
    elbow = idx[3]
    assert (np.sign(qf[ok, elbow]) != np.sign(q[ok, elbow])).all()


def test_sweep_spreads_exact_solutions_along_the_self_motion(robots_dir):
    r = get_robot("gr1t1_fourier", robots_dir)
    sv = r.solver
    q = r.smooth_q_path(20, 0.03, 1)
    W = r.frames(q)[2][:, 1]
    C, M = BranchRepair(sv)._sweep("right", q, W, 3.6e-3, 0.1, 10)
    idx = sv.arm["right"].q
    assert M.sum(1).min() >= 10  # every frame gets many exact solutions
    qf = np.repeat(q, C.shape[1], 0)
    qf[:, idx] = C.reshape(-1, len(idx))
    _, _, P, _ = r.frames(qf)
    ok = M.ravel()
    err = np.linalg.norm(P[ok, 1, :3, 3] - np.repeat(W, C.shape[1], 0)[ok, :3, 3], axis=-1)
    assert err.max() < 3.6e-3
    # spread along the self-motion, not one posture: joints differ by far more than the step
    span = np.where(M[..., None], C, np.nan)
    assert (np.nanmax(span, 1) - np.nanmin(span, 1)).max(-1).min() > 0.5
