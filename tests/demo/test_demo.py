"""`innon demo` is a shortened `innon eval run` (preset `demo`) and says how short it is."""

from __future__ import annotations

import json

import pytest

from innon.cli import main
from innon.evaluation.presets import get_preset

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def test_demo_presets_are_a_shortened_quick():
    demo, quick = get_preset("demo"), get_preset("quick")
    assert demo.tasks == quick.tasks and demo.variants == quick.variants and demo.splits == quick.splits
    assert demo.trials < quick.trials and demo.steps < quick.steps
    assert demo.human_episodes < quick.human_episodes and demo.robot_episodes < quick.robot_episodes


def test_space_only(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--space-only", "--frames", "12"]) == 0
    assert (tmp_path / "example_human.npz").is_file() and (tmp_path / "example_human.png").is_file()
    assert "unified human-centric" in capsys.readouterr().out


def test_demo_runs_the_evaluation_at_its_smallest(tmp_path, capsys):
    args = ["demo", "--out", str(tmp_path), "--no-progress", "--model-config", "tiny", "--human-episodes", "2",
            "--robot-episodes", "2", "--steps", "2", "--batch-size", "4", "--trials", "1", "--seconds", "0.5",
            "--variants", "human0", "human0-no-disc", "--probe-samples-per-episode", "3", "--workers", "1"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "1 trials per cell and 2 training steps" in out and "--preset quick" in out
    doc = json.loads((tmp_path / "results.json").read_text())
    assert set(doc["variants"]) == {"human0", "human0-no-disc"}
    assert doc["meta"]["preset"]["name"] == "demo" and doc["meta"]["preset"]["trials"] == 1
    assert "innon demo (1 trials per cell" in (tmp_path / "results.md").read_text()
