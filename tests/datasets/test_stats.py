"""Streaming statistics: exact merging, masks, quantile accuracy, serialisation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from innon.datasets.stats import (
    DEFAULT_GRID,
    Grid,
    RunningStats,
    StatsError,
    lerobot_entry,
    lerobot_stats,
    load_stats_state,
    merge_all,
    merge_groups,
    quantile_key,
    stats_state,
)


def _data(rng, n, d, loc=0.0, scale=1.0):
    x = rng.normal(loc, scale, (n, d))
    x[:, 0] = rng.uniform(0.0, 0.2, n)  # gripper-like, positive
    x[:, 1] = rng.uniform(-1, 1, n)  # rot6d-like
    return x


def _bin_width_at(v):
    lo, hi = DEFAULT_GRID.bin_edges(DEFAULT_GRID.bin_index(np.asarray(v, np.float64)))
    return hi - lo


def test_moments_and_extrema_match_numpy_under_masks():
    rng = np.random.default_rng(0)
    x = _data(rng, 5000, 6, loc=3.0, scale=0.01)  # large mean, small spread: stresses the variance update
    mask = rng.random(x.shape) > 0.3
    s = RunningStats(6)
    for i in range(0, len(x), 777):  # uneven chunks
        s.update(x[i : i + 777], mask[i : i + 777])
    for d in range(6):
        v = x[mask[:, d], d]
        assert s.count[d] == len(v)
        np.testing.assert_allclose(s.mean[d], v.mean(), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(s.std[d], v.std(), rtol=1e-9)
        assert s.min[d] == v.min() and s.max[d] == v.max()
    assert s.frames == 5000


def test_merged_stats_equal_stats_of_concatenated_data():
    rng = np.random.default_rng(1)
    # Three "datasets" with different ranges: a grid fixed from the first one's range would fail.
    parts = [_data(rng, 3000, 5, 0.0, 0.05), _data(rng, 200, 5, 2.0, 1.0), _data(rng, 1500, 5, -40.0, 5.0)]
    masks = [rng.random(p.shape) > 0.2 for p in parts]
    separate = [RunningStats(5).update(p, m) for p, m in zip(parts, masks)]
    merged = merge_all(separate)
    whole = RunningStats(5).update(np.concatenate(parts), np.concatenate(masks))
    np.testing.assert_array_equal(merged.hist, whole.hist)
    np.testing.assert_array_equal(merged.count, whole.count)
    a, b = merged.summary(), whole.summary()
    for key in ("mean", "std", "min", "max", "q01", "q99"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-10, atol=1e-12, err_msg=key)
    # And the merged quantiles are the quantiles of the concatenated data within one bin width,
    # far from what a count-weighted mean of per-dataset quantiles would give.
    cat, cmask = np.concatenate(parts), np.concatenate(masks)
    for d in range(5):
        v = cat[cmask[:, d], d]
        for q in (0.01, 0.5, 0.99):
            exact = np.quantile(v, q)
            got = merged.quantile(q)[d]
            assert abs(got - exact) <= _bin_width_at(exact) + 1e-12, (d, q, got, exact)
    wmean_q01 = sum(s.count[2] * s.quantile(0.01)[2] for s in separate) / sum(s.count[2] for s in separate)
    assert abs(wmean_q01 - merged.quantile(0.01)[2]) > 1.0


def test_merge_order_does_not_matter_and_inputs_untouched():
    rng = np.random.default_rng(2)
    parts = [RunningStats(3).update(rng.normal(i, 1 + i, (100 * (i + 1), 3))) for i in range(4)]
    before = parts[0].to_dict()
    m1 = merge_all(parts)
    m2 = merge_all(parts[::-1])
    assert parts[0].to_dict() == before
    np.testing.assert_array_equal(m1.hist, m2.hist)
    np.testing.assert_allclose(m1.mean, m2.mean, rtol=1e-12)
    np.testing.assert_allclose(m1.std, m2.std, rtol=1e-12)


def test_quantiles_exact_for_constant_and_discrete_data():
    s = RunningStats(3).update(
        np.stack([np.zeros(50), np.ones(50), np.r_[np.zeros(25), np.full(25, 2.0)]], 1)
    )
    summ = s.summary((0.01, 0.5, 0.99))
    assert summ["q01"] == [0.0, 1.0, 0.0]
    assert summ["q99"][:2] == [0.0, 1.0]
    assert abs(summ["q99"][2] - 2.0) <= _bin_width_at(2.0)
    assert s.quantile(1.0)[2] == 2.0 and s.quantile(0.0)[2] == 0.0


def test_fully_masked_dimension_reports_zero_count():
    x = np.random.default_rng(3).normal(size=(10, 3))
    mask = np.ones_like(x, bool)
    mask[:, 1] = False
    x[:, 1] = np.nan  # masked NaN is fine
    s = RunningStats(3).update(x, mask)
    summ = s.summary()
    assert summ["count"] == [10, 0, 10]
    assert summ["mean"][1] == 0.0 and summ["std"][1] == 0.0
    json.dumps(summ, allow_nan=False)


def test_non_finite_in_valid_slot_is_an_error_unless_ignored():
    x = np.ones((4, 2))
    x[2, 1] = np.nan
    with pytest.raises(StatsError, match=r"ep7.*row 2, dim 1"):
        RunningStats(2).update(x, where="ep7")
    s = RunningStats(2).update(x, ignore_nan=True)
    assert s.count.tolist() == [4, 3]


def test_shape_errors_name_the_source():
    with pytest.raises(StatsError, match="observation.state"):
        RunningStats(59, name="observation.state").update(np.zeros((3, 58)))
    with pytest.raises(StatsError, match="mask shape"):
        RunningStats(2).update(np.zeros((3, 2)), np.ones((2, 2), bool))


def test_round_trip_through_json_then_merge():
    rng = np.random.default_rng(4)
    a = RunningStats(4, name="action").update(rng.normal(size=(300, 4)), rng.random((300, 4)) > 0.5)
    b = RunningStats(4, name="action").update(rng.normal(5, 2, size=(100, 4)))
    a2 = RunningStats.from_dict(json.loads(json.dumps(a.to_dict(), allow_nan=False)))
    np.testing.assert_array_equal(a2.hist, a.hist)
    assert a2.summary() == a.summary()
    assert merge_all([a2, b]).summary() == merge_all([a, b]).summary()
    empty = RunningStats.from_dict(json.loads(json.dumps(RunningStats(2).to_dict())))
    assert empty.summary()["count"] == [0, 0]


def test_incompatible_merges_rejected():
    with pytest.raises(StatsError, match="dim"):
        RunningStats(2).merge(RunningStats(3))
    with pytest.raises(StatsError, match="grid"):
        RunningStats(2).merge(RunningStats(2, grid=Grid(relative_bin_width=0.01)))
    bad = RunningStats(2).update(np.ones((3, 2))).to_dict()
    bad["count"] = [3]
    with pytest.raises(StatsError, match="count"):
        RunningStats.from_dict(bad, where="meta/stats_state.json")


def test_lerobot_entries_and_grouped_state():
    rng = np.random.default_rng(5)
    state = RunningStats(59).update(rng.normal(size=(40, 59)))
    img = RunningStats(3).update(rng.random((40 * 16, 3)))
    img.frames = 40
    out = lerobot_stats(
        {"observation.state": state, "observation.images.head": img}, {"observation.images.head": (3, 1, 1)}
    )
    assert set(out["observation.state"]) == {
        "min",
        "max",
        "mean",
        "std",
        "count",
        "q01",
        "q10",
        "q50",
        "q90",
        "q99",
    }
    assert out["observation.state"]["count"] == [40]
    assert np.asarray(out["observation.images.head"]["mean"]).shape == (3, 1, 1)
    assert len(lerobot_entry(state)["q99"]) == 59
    groups = {"human": {"action": state}, "g1_inspire": {"action": state.copy()}}
    back = load_stats_state(json.loads(json.dumps(stats_state(groups))))
    merged = merge_groups(back, groups)
    assert merged["human"]["action"].frames == 80
    assert quantile_key(0.01) == "q01" and quantile_key(0.5) == "q50" and quantile_key(0.995) == "q99_5"


def test_torch_input_accepted():
    torch = pytest.importorskip("torch")
    x = torch.randn(20, 3)
    s = RunningStats(3).update(x, torch.ones(20, 3, dtype=torch.bool))
    np.testing.assert_allclose(s.mean, x.numpy().astype(np.float64).mean(0), rtol=1e-6)
