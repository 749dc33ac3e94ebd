"""Fixtures for the training tests."""

from __future__ import annotations

import pytest

from .synth import write_mixed


@pytest.fixture(scope="session")
def mixed_dataset(tmp_path_factory):
    return write_mixed(tmp_path_factory.mktemp("mixed") / "data")
