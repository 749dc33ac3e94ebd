"""Fixtures for the deployment tests: a real tiny Human0 checkpoint with random weights."""

from __future__ import annotations

import pytest

ROBOT = "innon_humanoid"  # built in: needs no external files


@pytest.fixture(scope="session")
def checkpoint_dir(tmp_path_factory):
    from innon.serve.checkpoint import write_random_checkpoint

    return write_random_checkpoint(tmp_path_factory.mktemp("tiny_human0"), "tiny", ("human", ROBOT))


@pytest.fixture(scope="session")
def serve_policy(checkpoint_dir):
    from innon.serve import load_policy

    # a fixed noise seed makes every reply reproducible, so tests can check answers exactly
    return load_policy(checkpoint_dir, seed=0, embodiments=(ROBOT,))
