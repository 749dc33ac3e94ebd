"""Fixtures for the sim tests: offscreen GL before mujoco is imported, official robot files."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

OFFICIAL = {
    "g1_inspire": "unitree_g1/g1_29dof_rev_1_0_with_inspire_hand_DFQ.urdf",
    "h1_inspire": "h1_inspire_hat/urdf/h1_inspire.urdf",
    "gr1t1_fourier": "fourier_gr1t1/urdf/gr1t1_fourier_hand_6dof.urdf",
}


@pytest.fixture(scope="session")
def official(robots_dir):
    """name -> path of the official URDF (skips the test when absent)."""

    def get(name: str):
        p = robots_dir / OFFICIAL[name]
        if not p.is_file():
            pytest.skip(f"{p} not found")
        return p

    return get


@pytest.fixture(scope="session")
def gr1_source(robots_dir):
    from innon.sim import robot_source

    p = robots_dir / OFFICIAL["gr1t1_fourier"]
    if not p.is_file():
        pytest.skip(f"{p} not found")
    return robot_source(p, name="gr1t1")


@pytest.fixture(scope="session")
def builtin_robot():
    """The package's own primitive-shape humanoid (no external files): an `innon.robots` robot
    when that stage is importable, else its URDF with MuJoCo's joint order."""
    try:
        from innon.robots import load_robot

        return load_robot("innon_humanoid")
    except ImportError:
        pass
    from pathlib import Path

    import innon
    from innon.sim import robot_source

    p = Path(innon.__file__).parent / "robots" / "assets" / "innon_humanoid" / "innon_humanoid.urdf"
    if not p.is_file():
        pytest.skip(f"built-in humanoid not found at {p}")
    return robot_source(p, name="innon_humanoid")
