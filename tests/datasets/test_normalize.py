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
