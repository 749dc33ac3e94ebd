"""Fixtures for the deployment tests: a real tiny Human0 checkpoint with random weights."""

from __future__ import annotations

import numpy as np
import pytest

ROBOT = "innon_humanoid"  # built in: needs no external files


def feature_stats(rng: np.random.Generator):
    from innon.datasets.normalize import FeatureStats

    mean = rng.normal(size=59) * 0.1
    std = np.abs(rng.normal(size=59)) * 0.1 + 0.05
    return FeatureStats(tuple(mean), tuple(std), tuple(mean - 2 * std), tuple(mean + 2 * std), (100,) * 59)


def write_tiny_checkpoint(directory, seed: int = 0):
    """A tiny Human0 with random weights, saved with a normaliser, as a checkpoint directory."""
    import torch

    from innon.datasets.normalize import Normalizer
    from innon.model import Human0, get_config

    torch.manual_seed(seed)
    Human0(get_config("tiny")).save_pretrained(directory)
    rng = np.random.default_rng(seed)
    stats = {
        e: {"observation.state": feature_stats(rng), "action": feature_stats(rng)} for e in ("human", ROBOT)
    }
    Normalizer(stats, mode="quantile").save(directory / "normalizer.json")
    return directory


@pytest.fixture(scope="session")
def checkpoint_dir(tmp_path_factory):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("tiny_human0"))


@pytest.fixture(scope="session")
def serve_policy(checkpoint_dir):
    from innon.serve import load_policy

    # a fixed noise seed makes every reply reproducible, so tests can check answers exactly
    return load_policy(checkpoint_dir, seed=0, embodiments=(ROBOT,))
