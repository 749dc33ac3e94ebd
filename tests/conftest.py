"""Shared test fixtures. Official robot descriptions and format examples live in ../shared."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.wandb_offline import wandb_offline  # noqa: F401 (a fixture for tests/train and tests/evaluation)

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("INNON_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"../shared not found at {SHARED} (set INNON_SHARED): official files are needed")
    return SHARED


@pytest.fixture(scope="session")
def robots_dir(shared_dir) -> Path:
    d = shared_dir / "robots"
    if not d.is_dir():
        pytest.skip(f"official robot descriptions not found at {d}")
    return d


@pytest.fixture
def one_torch_thread():
    """Tiny tensors: OpenMP threads only add contention on the shared CPU (restored afterwards)."""
    import torch  # here, not at the top: tests of torch-free start-up share this conftest

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
