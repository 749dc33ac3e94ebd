"""The probe finds the embodiment where the features carry it, and does not where they do not."""

from __future__ import annotations

import numpy as np
import pytest

from innon.analysis import ProbeError, fit_probe, plot_confusion, plot_probabilities


def _features(separable: bool, n_eps: int = 40, per_ep: int = 5, dim: int = 24, seed: int = 0):
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.arange(n_eps) % 2, per_ep)
    groups = np.repeat(np.arange(n_eps), per_ep)
    # per-episode offsets (as real episodes differ), the same for both classes' distributions
    X = 0.1 * rng.normal(size=(n_eps, dim))[groups] + 0.3 * rng.normal(size=(len(labels), dim))
    if separable:
        X[:, 3] += 3.0 * (2 * labels - 1)  # the embodiment shows in one direction
    return X, labels, groups


def test_separable_features_are_decoded(tmp_path):
    res = fit_probe(*_features(True))
    assert res.accuracy >= 0.95 and res.balanced_accuracy >= 0.95
    assert np.asarray(res.confusion).trace() >= 0.95 * res.n_test
    p, y = np.asarray(res.p_human), np.asarray(res.labels)
    assert np.median(p[y == 1]) > 0.9 and np.median(p[y == 0]) < 0.1
    png = plot_confusion(res, tmp_path / "cm.png")
    box = plot_probabilities({"vanilla": res}, tmp_path / "box.png")
    assert png.stat().st_size > 5000 and box.stat().st_size > 5000


def test_invariant_features_are_not():
    accs = [fit_probe(*_features(False, seed=s)).balanced_accuracy for s in range(4)]
    assert 0.25 < np.mean(accs) < 0.75  # chance, not the 100 % of the separable case


def test_split_holds_out_whole_episodes_of_both_classes():
    X, y, g = _features(True)
    res = fit_probe(X, y, g)
    assert res.n_test % 5 == 0 and set(res.labels) == {0, 1}
    with pytest.raises(ProbeError, match="needs >= 2 robot episodes"):
        fit_probe(X[:20], np.r_[np.zeros(10), np.ones(10)].astype(int), np.r_[np.zeros(10), np.ones(10)])
