"""Per-embodiment normalisation: modes, exact inverses, masks, mixed batches, save/load."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from innon.datasets.normalize import FeatureStats, NormalizeError, Normalizer
from innon.datasets.stats import RunningStats
from innon.space import layout


def _groups(rng):
    human = rng.normal(0.3, 0.1, (2000, layout.DIM))
    robot = rng.normal(-1.0, 2.0, (1000, layout.DIM))
    rmask = np.ones_like(robot, bool)
    rmask[:, layout.FINGERTIPS["left"]] = False  # a parallel-gripper robot: fingertips never valid
    rmask[:, layout.FINGERTIPS["right"]] = False
    return (
        {
            "human": {"action": RunningStats(layout.DIM).update(human)},
            "g1_inspire": {"action": RunningStats(layout.DIM).update(robot, rmask)},
        },
        human,
        robot,
    )


@pytest.mark.parametrize("mode", ["zscore", "quantile"])
def test_inverse_is_exact_numpy_and_torch(mode):
    rng = np.random.default_rng(0)
    groups, human, _ = _groups(rng)
    norm = Normalizer.from_running(groups, mode=mode)
    x = human[:64].reshape(8, 8, layout.DIM)  # (B, H, D) chunks
    y = norm.normalize(x, "human")
    np.testing.assert_allclose(norm.unnormalize(y, "human"), x, rtol=0, atol=1e-12)
    xt = torch.as_tensor(x, dtype=torch.float64)
    yt = norm.normalize(xt, "human")
    np.testing.assert_allclose(yt.numpy(), y, atol=1e-12)
    np.testing.assert_allclose(norm.unnormalize(yt, "human").numpy(), x, atol=1e-12)
    x32 = torch.tensor(x, dtype=torch.float32, requires_grad=True)
    back = norm.unnormalize(norm.normalize(x32, "human"), "human")
    assert back.dtype == torch.float32
    np.testing.assert_allclose(back.detach().numpy(), x, atol=1e-5)
    back.sum().backward()  # differentiable for the model's outputs
    assert x32.grad is not None


def test_modes_map_statistics_as_documented():
    rng = np.random.default_rng(1)
    groups, human, _ = _groups(rng)
    s = groups["human"]["action"].summary()
    q = Normalizer.from_running(groups, mode="quantile", eps=0.0)
    np.testing.assert_allclose(q.normalize(np.asarray(s["q01"]), "human"), -1.0, atol=1e-9)
    np.testing.assert_allclose(q.normalize(np.asarray(s["q99"]), "human"), 1.0, atol=1e-9)
    z = Normalizer.from_running(groups, mode="zscore", eps=0.0)
    y = z.normalize(human, "human")
    np.testing.assert_allclose(y.mean(0), 0.0, atol=1e-9)
    np.testing.assert_allclose(y.std(0), 1.0, atol=1e-9)


def test_masked_and_never_valid_slots_untouched():
    rng = np.random.default_rng(2)
    groups, _, robot = _groups(rng)
    norm = Normalizer.from_running(groups, mode="zscore")
    x = robot[:5].astype(np.float32)
    mask = np.ones_like(x, bool)
    mask[:, layout.GRIPPER["left"]] = False
    y = norm.normalize(x, "g1_inspire", mask=mask)
    assert y.dtype == np.float32
    np.testing.assert_array_equal(y[:, layout.GRIPPER["left"]], x[:, layout.GRIPPER["left"]])
    np.testing.assert_array_equal(y[:, layout.FINGERTIPS["right"]], x[:, layout.FINGERTIPS["right"]])
    assert not np.allclose(y[:, layout.HEAD], x[:, layout.HEAD])
    np.testing.assert_allclose(norm.unnormalize(y, "g1_inspire", mask=mask), x, atol=1e-5)


def test_mixed_embodiment_batch_matches_per_sample():
    rng = np.random.default_rng(3)
    groups, human, robot = _groups(rng)
    norm = Normalizer.from_running(groups)
    x = np.stack([human[:4], robot[:4]])  # (2, H=4, D)
    names = ["human", "g1_inspire"]
    y = norm.normalize(x, names)
    for i, e in enumerate(names):
        np.testing.assert_allclose(y[i], norm.normalize(x[i], e))
    ids = torch.tensor([norm.embodiment_index(e) for e in names])
    yt = norm.normalize(torch.as_tensor(x), ids)
    np.testing.assert_allclose(yt.numpy(), y, atol=1e-12)


def test_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    groups, human, _ = _groups(rng)
    norm = Normalizer.from_running(groups, mode="quantile")
    path = norm.save(tmp_path / "ckpt" / "normalizer.json")
    json.loads(path.read_text())  # strict JSON
    back = Normalizer.load(path)
    assert back.mode == "quantile" and back.embodiments == norm.embodiments
    np.testing.assert_array_equal(back.normalize(human[:10], "human"), norm.normalize(human[:10], "human"))


def test_errors_are_clear(tmp_path):
    rng = np.random.default_rng(5)
    groups, human, _ = _groups(rng)
    norm = Normalizer.from_running(groups)
    with pytest.raises(NormalizeError, match=r"embodiment 'h1_inspire'.*have"):
        norm.normalize(human[:2], "h1_inspire")
    with pytest.raises(NormalizeError, match="feature 'observation.state'"):
        norm.normalize(human[:2], "human", feature="observation.state")
    with pytest.raises(NormalizeError, match="mode"):
        Normalizer({"human": {"action": FeatureStats.from_running(groups["human"]["action"])}}, mode="minmax")
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(NormalizeError, match="bad.json"):
        Normalizer.load(tmp_path / "bad.json")
    with pytest.raises(NormalizeError, match="missing.json"):
        Normalizer.load(tmp_path / "missing.json")


def _constant_head_robot(rng, n=500):
    """Robot data whose head never moves (its head is bolted to the torso): q01 == q99 there."""
    x = rng.normal(0.0, 0.2, (n, layout.DIM))
    x[:, layout.HEAD_POSITION] = (0.05, 0.0, 1.2)
    return x


@pytest.mark.parametrize("mode", ["zscore", "quantile"])
def test_near_constant_slots_get_a_minimum_scale(mode, tmp_path):
    rng = np.random.default_rng(6)
    x = _constant_head_robot(rng)
    norm = Normalizer.from_running({"g1_inspire": {"action": RunningStats(layout.DIM).update(x)}}, mode=mode)
    # a 0.1 mm offset of the head (tracking noise, another unit of the same robot) stays small:
    # it normalised to ~199 with a scale of eps/2
    probe = x[:1].copy()
    probe[0, layout.HEAD_POSITION] += 1e-4
    y = norm.normalize(probe, "g1_inspire")
    assert np.abs(y[0, layout.HEAD_POSITION]).max() <= 0.011
    assert np.abs(y[0, layout.HEAD_POSITION]).max() >= 0.009  # 1e-4 m / the 1 cm floor
    # slots that vary keep their own scale, and the inverse stays exact
    ref = Normalizer.from_running(
        {"g1_inspire": {"action": RunningStats(layout.DIM).update(x)}},
        mode=mode,
        min_scale={"action": np.full(layout.DIM, 1e-9)},
    )
    np.testing.assert_array_equal(
        y[:, layout.WRIST["left"]], ref.normalize(probe, "g1_inspire")[:, layout.WRIST["left"]]
    )
    np.testing.assert_allclose(norm.unnormalize(y, "g1_inspire"), probe, atol=1e-12)
    # the minima travel with the statistics
    back = Normalizer.load(norm.save(tmp_path / "n.json"))
    np.testing.assert_array_equal(back.normalize(probe, "g1_inspire"), y)
    custom = Normalizer.load(ref.save(tmp_path / "custom.json"))
    np.testing.assert_array_equal(custom.min_scale["action"], 1e-9)


def test_minimum_scales_per_slot_kind_and_old_files():
    from innon.datasets.normalize import default_min_scale

    floor = default_min_scale(layout.DIM)
    assert floor[layout.HEAD_POSITION].tolist() == [0.01] * 3
    assert floor[layout.WRIST_ROTATION["right"]].tolist() == [0.01] * 6
    assert floor[layout.FINGERTIPS["left"]].tolist() == [0.005] * 15
    assert floor[layout.GRIPPER["right"]] == 0.005
    rng = np.random.default_rng(7)
    norm = Normalizer.from_running(
        {"g1_inspire": {"action": RunningStats(layout.DIM).update(_constant_head_robot(rng))}}
    )
    old = norm.to_dict()
    del old["min_scale"]  # written before the minima existed: the defaults apply
    np.testing.assert_array_equal(Normalizer.from_dict(old).min_scale["action"], floor)


def test_bad_minimum_scales_and_non_finite_statistics_are_errors(tmp_path):
    rng = np.random.default_rng(8)
    groups, _, _ = _groups(rng)
    with pytest.raises(NormalizeError, match="min_scale must be 59 positive"):
        Normalizer.from_running(groups, min_scale={"action": np.zeros(layout.DIM)})
    with pytest.raises(NormalizeError, match="without statistics.*'acton'"):
        Normalizer.from_running(groups, min_scale={"acton": np.ones(layout.DIM)})
    d = Normalizer.from_running(groups).to_dict()
    d["embodiments"]["human"]["action"]["q99"][5] = float("nan")
    path = tmp_path / "nan.json"
    path.write_text(json.dumps(d))  # Python's json writes and reads NaN
    with pytest.raises(
        NormalizeError, match=r"nan.json: human/action: non-finite statistics \(first at dim 5\)"
    ):
        Normalizer.load(path)
