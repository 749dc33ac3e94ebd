"""The single-frame (deployment) solver agrees with the batched one and keeps its guarantees."""

import numpy as np

from innon.robots.ik import IKOptions, Retargeter
from innon.space import layout


def _trajectory(r, T, seed):
    rng = np.random.default_rng(seed)
    keys = r.random_q(3, rng, margin=0.15)
    t = np.linspace(0, 2, T)
    return r.apply_mimic(np.stack([np.interp(t, np.arange(3), keys[:, j]) for j in range(r.nq)], 1))


def _agree(a, b):
    # same steps, different float summation order: converged hands may stop one tiny step apart
    np.testing.assert_allclose(a.q, b.q, atol=1e-4)
    np.testing.assert_allclose(a.wrist_position_error, b.wrist_position_error, atol=1e-6)
    np.testing.assert_allclose(a.wrist_rotation_error, b.wrist_rotation_error, atol=1e-5)
    # the batched solver reports tips from before its last (micrometre) step, this one the final ones
    np.testing.assert_allclose(a.fingertip_error, b.fingertip_error, atol=2e-5)
    for k in ("reached", "wrist_reached", "hand_reached", "target_valid"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def test_single_frame_matches_batched_along_a_warm_started_sequence(any_robot):
    r = any_robot
    batched = Retargeter(r, IKOptions(single_frame=False))
    hc, mask = r.forward(_trajectory(r, 12, 5))
    q = r.nominal_q
    for t in range(hc.shape[0]):
        for objective in ("vector", "dexpilot"):
            one = r.retarget(hc[t : t + 1], mask[t : t + 1], q_init=q, source="robot", objective=objective)
            ref = batched.solve(hc[t : t + 1], mask[t : t + 1], q_init=q, source="robot", objective=objective)
            _agree(one, ref)
        assert np.isfinite(one.q).all() and (one.q >= r.lower).all() and (one.q <= r.upper).all()
        q = one.q[0]
    assert one.reached.all()


def test_single_frame_bad_targets_match_batched(humanoid):
    r = humanoid
    batched = Retargeter(r, IKOptions(single_frame=False))
    q_prev = r.random_q(1, np.random.default_rng(1))[0]
    hc, mask = r.forward(r.random_q(6, np.random.default_rng(2)))
    hc, mask = hc.copy(), mask.copy()
    hc[0, layout.WRIST_POSITION["left"]] = np.nan
    hc[1, layout.WRIST_POSITION["right"]] = [10.0, 0.0, 0.0]
    hc[2, layout.FINGERTIPS["left"]] = 5.0
    hc[3, layout.WRIST_ROTATION["right"]] = 0.0
    hc[4] = np.nan
    mask[5, layout.FINGERTIPS["right"]] = False
    for t in range(6):
        one = r.retarget(hc[t : t + 1], mask[t : t + 1], q_init=q_prev, source="robot")
        _agree(one, batched.solve(hc[t : t + 1], mask[t : t + 1], q_init=q_prev, source="robot"))
        assert np.isfinite(one.q).all() and (one.q >= r.lower).all() and (one.q <= r.upper).all()
    # invalid targets hold the warm start
    one = r.retarget(hc[4:5], mask[4:5], q_init=q_prev, source="robot")
    np.testing.assert_allclose(one.q[0], r.apply_mimic(r.clip(q_prev)[None])[0])
    assert not one.target_valid.any()


def test_single_frame_human_source(humanoid):
    from innon.space.example import example_sequence

    r = humanoid
    batched = Retargeter(r, IKOptions(single_frame=False))
    hs, hm = example_sequence(8).to_flat()
    q = r.nominal_q
    for t in range(8):
        one = r.retarget(hs[t : t + 1], hm[t : t + 1], q_init=q, source="human")
        _agree(one, batched.solve(hs[t : t + 1], hm[t : t + 1], q_init=q, source="human"))
        q = one.q[0]
