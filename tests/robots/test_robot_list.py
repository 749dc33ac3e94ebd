"""Adding a robot is one YAML: the robot tests parametrise over `list_robots()` (conftest.py), so a
new config in ``innon/robots/configs`` is tested without touching a test. Checked here with a
temporary configs folder (the built-in YAMLs plus a copy of the humanoid under a new name) put in
place by a pytest plugin, in a separate pytest run."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import yaml

import innon
from innon.robots import list_robots
from innon.robots.config import CONFIG_DIR

from .conftest import ROBOTS

REPO = Path(__file__).resolve().parents[2]

PLUGIN = """
from pathlib import Path

import innon.robots.config

innon.robots.config.CONFIG_DIR = Path(__file__).parent / "configs"
"""


def test_the_robot_fixture_covers_list_robots():
    assert ROBOTS == tuple(list_robots()) and len(ROBOTS) >= 5


def _pytest(tmp_path, *args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(Path(innon.__file__).parents[1])]))
    cmd = [
        sys.executable,
        "-m",
        "pytest",
        "-o",
        "addopts=",
        "-p",
        "redirect_configs",
        "-p",
        "no:cacheprovider",
    ]
    cmd += args
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_a_new_robot_yaml_is_picked_up_by_the_robot_tests(tmp_path):
    configs = tmp_path / "configs"
    configs.mkdir()
    for p in CONFIG_DIR.glob("*.yaml"):
        (configs / p.name).write_text(p.read_text())
    d = yaml.safe_load((CONFIG_DIR / "innon_humanoid.yaml").read_text())
    d["name"] = "tmp_bot"
    (configs / "tmp_bot.yaml").write_text(yaml.safe_dump(d))
    (tmp_path / "redirect_configs.py").write_text(PLUGIN)

    out = _pytest(tmp_path, "--collect-only", "-q", "tests/robots")
    assert out.returncode == 0, out.stdout + out.stderr
    ids = out.stdout.split()
    # every test parametrised over the robots runs for the new one too
    per_robot = {re.sub(r"\[innon_humanoid\]$", "", i) for i in ids if i.endswith("[innon_humanoid]")}
    assert len(per_robot) >= 4, ids
    for test in per_robot:
        got = {i[len(test) + 1 : -1] for i in ids if i.startswith(test + "[")}
        assert got == set(list_robots()) | {"tmp_bot"}, (test, got)

    run = _pytest(tmp_path, "-q", "tests/robots/test_fk.py", "-k", "tmp_bot", "-rA")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "2 passed" in run.stdout and "[tmp_bot]" in run.stdout, run.stdout
