"""Streaming statistics: exact merging, masks, quantile accuracy, serialisation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from innon.datasets.stats import (
    DEFAULT_GRID,
    LEROBOT_QUANTILES,
    Grid,
    RunningStats,
    SparseStats,
    StatsError,
    decode_hist,
    discrete_summary,
    encode_hist,
    exact_summary,
    lerobot_entry,
    lerobot_stats,
    load_stats_state,
    merge_all,
    merge_groups,
    quantile_key,
    sparse_stats,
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


def test_sparse_stats_merge_bit_for_bit_like_update():
    rng = np.random.default_rng(6)
    x = _data(rng, 400, 5, loc=0.5, scale=0.2)
    mask = rng.random(x.shape) > 0.25
    x[~mask] = np.nan  # masked NaN is fine
    dense = RunningStats(5).update(x[:150], mask[:150]).update(x[150:], mask[150:])
    sparse = RunningStats(5).add(sparse_stats(x[:150], mask[:150])).add(sparse_stats(x[150:], mask[150:]))
    for key in ("hist", "count", "mean", "m2", "min", "max"):
        np.testing.assert_array_equal(getattr(sparse, key), getattr(dense, key), err_msg=key)
    assert sparse.frames == dense.frames == 400
    # Batched: the histogram identical, moments combined as groups (equal to rounding).
    batched = RunningStats(5).add_all(
        [sparse_stats(x[i : i + 50], mask[i : i + 50]) for i in range(0, 400, 50)]
    )
    np.testing.assert_array_equal(batched.hist, dense.hist)
    np.testing.assert_allclose(batched.mean, dense.mean, rtol=1e-13)
    np.testing.assert_allclose(batched.m2, dense.m2, rtol=1e-10)
    # Packed and dict forms round-trip exactly.
    s = sparse_stats(x, mask, name="action")
    raw, head = s.pack()
    for back in (SparseStats.unpack(raw, json.loads(json.dumps(head))), SparseStats.from_dict(s.to_dict())):
        for key in ("bins", "counts", "count", "mean", "m2", "min", "max"):
            np.testing.assert_array_equal(getattr(back, key), getattr(s, key), err_msg=key)
    with pytest.raises(StatsError, match="malformed"):
        SparseStats.unpack(raw[:-3], head)


def test_quantiles_of_merged_episode_partials_within_one_bin_of_the_concatenation():
    """The property assembly relies on: per-episode sparse statistics, serialised, merged over
    hundreds of episodes in any grouping, give the concatenation's quantiles within one bin."""
    rng = np.random.default_rng(7)
    eps = [
        rng.normal(rng.uniform(-1, 1), rng.uniform(0.01, 0.3), (rng.integers(20, 90), 4)) for _ in range(300)
    ]
    masks = [rng.random(e.shape) > 0.1 for e in eps]
    parts = [
        SparseStats.from_dict(json.loads(json.dumps(sparse_stats(e, m).to_dict())))
        for e, m in zip(eps, masks)
    ]
    merged = RunningStats(4)
    for i in range(0, len(parts), 64):
        merged.add_all(parts[i : i + 64])
    cat, cmask = np.concatenate(eps), np.concatenate(masks)
    np.testing.assert_array_equal(merged.hist, RunningStats(4).update(cat, cmask).hist)
    for d in range(4):
        v = cat[cmask[:, d], d]
        for q in (0.01, 0.1, 0.5, 0.9, 0.99):
            exact = np.quantile(v, q)
            assert abs(merged.quantile(q)[d] - exact) <= _bin_width_at(exact) + 1e-12, (d, q)


def test_exact_summaries_equal_numpy():
    rng = np.random.default_rng(8)
    x = rng.normal(size=(97, 6))
    valid = rng.random(x.shape) > 0.3
    valid[:, 4] = False  # never valid: zeros
    valid[:, 5] = False
    valid[3, 5] = True  # one value
    s = exact_summary(x, valid)
    for d in range(6):
        v = x[valid[:, d], d]
        if not len(v):
            assert s["count"][d] == 0 and s["mean"][d] == 0 and s["q50"][d] == 0
            continue
        for q in LEROBOT_QUANTILES:
            assert s[quantile_key(q)][d] == np.quantile(v, q), (d, q)
        assert s["min"][d] == v.min() and s["max"][d] == v.max()
        np.testing.assert_allclose([s["mean"][d], s["std"][d]], [v.mean(), v.std()], rtol=1e-12, atol=1e-15)
    pix = rng.integers(0, 256, (5000, 3)).astype(np.uint8)
    disc = discrete_summary(
        np.stack([np.bincount(pix[:, c], minlength=256) for c in range(3)]), np.arange(256) / 255
    )
    ref = exact_summary(pix / 255.0)
    for k in ("min", "max", "q01", "q10", "q50", "q90", "q99"):
        np.testing.assert_array_equal(disc[k], ref[k], err_msg=k)
    np.testing.assert_allclose(disc["mean"], ref["mean"], rtol=1e-12)
    np.testing.assert_allclose(disc["std"], ref["std"], rtol=1e-10)


def test_histogram_encoding_is_compact_and_reads_the_former_lists():
    rng = np.random.default_rng(9)
    for n in (0, 1, 300, 20000):
        bins = np.unique(rng.integers(0, 2**32 - 1, n))
        for counts in (
            rng.integers(0, 4, len(bins)),
            rng.integers(0, 2**40, len(bins)),
            1000 + 7 * np.arange(len(bins)),
        ):
            b, c = decode_hist(json.loads(json.dumps(encode_hist(bins, counts))))
            np.testing.assert_array_equal(b, bins)
            np.testing.assert_array_equal(c, counts)
    # A large smooth histogram (20M normal values): ~1.4 bytes per occupied bin, base64 included.
    s = RunningStats(1).update(rng.normal(0.1, 0.3, (2_000_000, 1)))
    d = s.to_dict()
    assert len(d["hist"]["data"]) < 1.6 * d["hist"]["nonzero"]
    # The former format (JSON lists of dim, bin, count) is still read, densely and sparsely.
    nz_d, nz_b = np.nonzero(s.hist)
    old = {**d, "hist": {"dim": nz_d.tolist(), "bin": nz_b.tolist(), "count": s.hist[nz_d, nz_b].tolist()}}
    np.testing.assert_array_equal(RunningStats.from_dict(old).hist, s.hist)
    np.testing.assert_array_equal(RunningStats(1).add(SparseStats.from_dict(old)).hist, s.hist)
    with pytest.raises(StatsError, match="encoding"):
        decode_hist({**d["hist"], "encoding": "zlib-delta/9"})
