"""Robots under test: every robot of `list_robots()`, so a new YAML in ``innon/robots/configs`` is
tested by itself (`test_conftest.py` checks that). Those whose description is not built in (the
official ones) need ../shared/robots and skip without it."""

from __future__ import annotations

import pytest

from innon.robots import list_robots, load_config, load_robot

ROBOTS = tuple(list_robots())
OFFICIAL = tuple(n for n in ROBOTS if not load_config(n).description.builtin)
_CACHE: dict = {}


def get_robot(name: str, robots_dir=None):
    if name not in _CACHE:
        _CACHE[name] = load_robot(name, assets=robots_dir, allow_download=False)
    return _CACHE[name]


@pytest.fixture(params=ROBOTS)
def any_robot(request):
    """Every robot of `list_robots()`."""
    if request.param in OFFICIAL:
        return get_robot(request.param, request.getfixturevalue("robots_dir"))
    return get_robot(request.param)


@pytest.fixture
def humanoid():
    return get_robot("innon_humanoid")


@pytest.fixture
def gripper_robot():
    return get_robot("innon_humanoid_gripper")
