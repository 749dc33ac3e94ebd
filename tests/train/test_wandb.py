"""`innon train ... --wandb` in wandb's offline mode: a run folder named after the run directory
with the same scalars as TensorBoard, resumed with the run; nothing reaches the network."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.wandb_offline import read_run

wandb = pytest.importorskip(
    "wandb", reason="the W&B switch needs the optional wandb (pip install 'innon[wandb]')"
)


def _train(data: Path, run: Path, steps: int, *extra: str) -> None:
    from innon.cli import main

    argv = ["train", "demo", "--steps", str(steps), "--batch-size", "4", "--data.path", str(data),
            "--out-dir", str(run), "--log-every", "1", "--no-progress", "--wandb", "--cpu-threads", "1", *extra]  # fmt: skip
    assert main(argv) == 0


def test_offline_run_has_the_tensorboard_scalars_and_resumes(mixed_dataset, tmp_path, wandb_offline):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "my-run"
    _train(mixed_dataset, run, 2)
    (folder,) = (run / "wandb").glob("offline-run-*")
    got = read_run(folder)
    assert got["name"] == "my-run" and got["project"] == "innon"  # named after the run directory
    assert got["id"] == (run / "wandb_run_id").read_text().strip()
    logged = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [m["step"] for m in logged] == sorted(got["history"]) == [1, 2]
    for m in logged:
        row = got["history"][m["step"]]
        for k, v in m.items():
            if k != "step":
                assert row[f"train/{k}"] == pytest.approx(v, rel=1e-6), k
    ea = EventAccumulator(str(run / "tensorboard"))
    ea.Reload()
    tb = set(ea.Tags()["scalars"])
    assert "train/loss" in tb and "train/disc_loss" in tb
    assert tb == {k for k in got["history"][1] if not k.startswith("_")}  # the same scalars as TensorBoard
    # --resume continues the same W&B run
    _train(mixed_dataset, run, 3, "--resume")
    folders = sorted((run / "wandb").glob("offline-run-*"))
    assert len(folders) == 2
    again = read_run([f for f in folders if f != folder][0])
    assert again["id"] == got["id"] and sorted(again["history"]) == [3]


def test_wandb_mode_key_and_missing_package_message(monkeypatch):
    from innon.train import resolve
    from innon.train.recipes import RecipeError

    assert resolve("demo", ["--wandb-mode", "offline"]).wandb_mode == "offline"
    with pytest.raises(RecipeError, match="wandb_mode"):
        resolve("demo", ["--wandb-mode", "sometimes"])
    import builtins

    from innon.train import tracking

    real = builtins.__import__
    monkeypatch.setattr(
        builtins,
        "__import__",
        lambda n, *a, **k: (_ for _ in ()).throw(ImportError(n)) if n == "wandb" else real(n, *a, **k),
    )
    with pytest.raises(RuntimeError, match=r"pip install 'innon\[wandb\]'"):
        tracking._wandb()
