"""Fixtures for the deployment tests."""

from __future__ import annotations

import numpy as np
import pytest

from innon.serve import Policy, RobotCache


@pytest.fixture(scope="session")
def serve_policy():
    # TEMPORARY until innon.model lands: a deterministic callable
    def predict(images, prompt, state, mask, embodiment):
        img = images["head"].astype(np.float32).mean() / 255.0
        return np.tile(state, (8, 1)) + img + len(prompt) * 1e-3

    return Policy(predict, action_horizon=8, robots=RobotCache(allowed=()))
