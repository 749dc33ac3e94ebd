"""Robots under test: the built-in humanoid always, the official ones when ../shared/robots exists."""

from __future__ import annotations

import pytest

from innon.robots import list_robots, load_config, load_robot

OFFICIAL = ("g1_inspire", "h1_inspire", "gr1t1_fourier")
BUILTIN = ("innon_humanoid", "innon_humanoid_gripper")
_CACHE: dict = {}


def get_robot(name: str, robots_dir=None):
    if name not in _CACHE:
        _CACHE[name] = load_robot(name, assets=robots_dir, allow_download=False)
    return _CACHE[name]


@pytest.fixture(params=BUILTIN + OFFICIAL)
def any_robot(request):
    if request.param in OFFICIAL:
        return get_robot(request.param, request.getfixturevalue("robots_dir"))
    return get_robot(request.param)


@pytest.fixture(params=list_robots())
def listed_robot(request):
    """Every robot of `list_robots()`; those whose description is not built in need ../shared/robots."""
    if load_config(request.param).description.builtin:
        return get_robot(request.param)
    return get_robot(request.param, request.getfixturevalue("robots_dir"))


@pytest.fixture
def humanoid():
    return get_robot("innon_humanoid")


@pytest.fixture
def gripper_robot():
    return get_robot("innon_humanoid_gripper")
