"""Safety limits (applied last) and the action-chunk broker."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from innon.serve.broker import BrokerConfig, ChunkBroker
from innon.serve.safety import SafetyConfig, SafetyFilter

LOWER = np.array([-1.0, -0.5, 0.0, -np.pi])
UPPER = np.array([1.0, 0.5, 1.7, np.pi])
VEL = np.array([2.0, 1.0, 0.0, np.inf])  # 0 and inf: the description gives no usable limit
DT = 1 / 30

adversarial = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e6, 1e6),
    st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 0.0]),
)


@settings(max_examples=200, deadline=None)
@given(
    targets=st.lists(st.lists(adversarial, min_size=4, max_size=4), min_size=1, max_size=40),
    replans=st.lists(st.booleans(), min_size=40, max_size=40),
    q0=st.lists(st.one_of(st.floats(-5, 5), st.just(np.nan)), min_size=4, max_size=4),
)
def test_commands_never_leave_limits_or_exceed_velocity(targets, replans, q0):
    cfg = SafetyConfig(velocity_scale=1.0, max_replan_jump=0.02, limit_margin=0.0, default_velocity=1.5)
    f = SafetyFilter(LOWER, UPPER, VEL, DT, cfg)
    prev = f.reset(q0)
    assert np.all(prev >= LOWER) and np.all(prev <= UPPER)
    vel = np.where(np.isfinite(VEL) & (VEL > 0), VEL, 1.5)
    for t, replanned in zip(targets, replans):
        q = f(np.array(t), replanned)
        assert np.all(np.isfinite(q))
        assert np.all(q >= LOWER) and np.all(q <= UPPER)
        bound = np.minimum(vel * DT, 0.02) if replanned else vel * DT
        assert np.all(np.abs(q - prev) <= bound + 1e-12)
        prev = q


def test_safety_tracks_reachable_targets_exactly_and_holds_on_nan():
    f = SafetyFilter(LOWER, UPPER, VEL, DT, SafetyConfig(velocity_scale=1.0, limit_margin=0.0, max_accel=1e6))
    f.reset(np.zeros(4))
    target = np.array([0.01, -0.01, 0.02, 0.0])
    np.testing.assert_allclose(f(target), target)
    q = f(np.array([np.nan, -0.01, 0.02, np.nan]))
    np.testing.assert_allclose(q, target)
    assert f.counts.nonfinite == 2
    q = f(np.array([0.9, -0.01, 0.02, 0.0]))  # far away: moves by one velocity step only
    assert q[0] == pytest.approx(0.01 + 2.0 * DT)
    assert f.counts.velocity_clipped == 1


def test_acceleration_is_limited_and_joints_brake_before_their_limits():
    accel = 6.0
    f = SafetyFilter(
        LOWER, UPPER, VEL, DT, SafetyConfig(velocity_scale=1.0, limit_margin=0.0, max_accel=accel)
    )
    prev = f.reset(np.zeros(4))
    v_prev = np.zeros(4)
    vs = []
    for t in range(120):  # bang-bang targets at and beyond the limits
        q = f(np.where(t % 40 < 20, UPPER + 1, LOWER - 1))
        v = (q - prev) / DT
        assert np.all(q >= LOWER) and np.all(q <= UPPER)
        room = np.minimum(UPPER - prev, prev - LOWER)
        # acceleration within the budget, except where braking for a limit demands more
        feasible = v_prev**2 <= 2 * accel * room + 1e-9
        assert np.all(np.abs(v - v_prev)[feasible] <= accel * DT + 1e-9)
        prev, v_prev = q, v
        vs.append(v)
    assert np.max(np.abs(vs)) > 0.5  # it does move


def test_broker_replans_every_k_steps_and_when_the_chunk_runs_out():
    b = ChunkBroker(BrokerConfig(replan_every=3))
    plans = []
    for step in range(10):
        if b.needs_plan(step):
            plans.append(step)
            b.add(step, np.full((5, 2), float(step)) + np.arange(5)[:, None])
        a, replanned = b.action(step)
        assert replanned == (step in plans)
        start = plans[-1]
        np.testing.assert_allclose(a, start + (step - start))
    assert plans == [0, 3, 6, 9]
    b = ChunkBroker(BrokerConfig(replan_every=10))
    b.add(0, np.zeros((4, 1)))
    assert not b.needs_plan(3) and b.needs_plan(4)


def test_temporal_ensembling_weights_older_chunks_more():
    m = 0.5
    b = ChunkBroker(BrokerConfig(replan_every=1, ensemble=True, ensemble_decay=m))
    b.add(0, np.full((3, 1), 0.0))
    b.add(1, np.full((3, 1), 10.0))
    b.add(2, np.full((3, 1), 20.0))
    a, replanned = b.action(2)
    w = np.exp(-m * np.arange(3))
    assert replanned
    assert a[0] == pytest.approx((w * [0, 10, 20]).sum() / w.sum())
    b.add(3, np.full((3, 1), 30.0))
    a, _ = b.action(3)  # the chunk from step 0 has expired
    assert a[0] == pytest.approx((w[:3] * [10, 20, 30]).sum() / w[:3].sum())
