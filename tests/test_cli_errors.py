"""User errors through the real `innon` entry point: one line on stderr naming the file and the
field, exit code 2, no traceback (issue 11, item 14). Every broken input is a real broken file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from innon.cli import main


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    from innon.serve.checkpoint import write_random_checkpoint

    return write_random_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "tiny", "tiny", ("human", "innon_humanoid")
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from tests.datasets.conftest_pipeline import write_dataset

    return write_dataset(tmp_path_factory.mktemp("ds") / "data", ((0, 4, "human", "pick", False),))


def one_line(capsys, argv: list[str]) -> str:
    """Run ``innon argv``; it must exit 2 with exactly one line on stderr (no traceback)."""
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert err[0].startswith(f"innon {argv[0]}"), err
    return err[0]


def broken_copy(
    src: Path, dst: Path, name: str, content: bytes | None = None, keep: int | None = None
) -> Path:
    shutil.copytree(src, dst)
    f = dst / name
    f.write_bytes(content if content is not None else f.read_bytes()[:keep])
    return dst


# ------------------------------------------------------------------------------------------ convert
def test_convert_missing_or_empty_source(tmp_path, capsys):
    line = one_line(capsys, ["convert", "egodex", str(tmp_path / "nope"), str(tmp_path / "out")])
    assert "nope" in line and "does not exist" in line
    (tmp_path / "empty").mkdir()
    line = one_line(capsys, ["convert", "egodex", str(tmp_path / "empty"), str(tmp_path / "out2")])
    assert "empty" in line and "no egodex episodes" in line
    assert not (tmp_path / "out2").exists()  # refused before anything was written


# ------------------------------------------------------------------------------------- dataset info
def test_dataset_info_on_a_folder_that_is_no_dataset(tmp_path, capsys):
    line = one_line(capsys, ["dataset", "info", str(tmp_path)])
    assert "meta/info.json" in line and "not a LeRobot v3 dataset" in line


def test_dataset_info_with_a_corrupt_info_json(dataset, tmp_path, capsys):
    info = json.loads((dataset / "meta" / "info.json").read_text())
    del info["fps"]
    d = broken_copy(dataset, tmp_path / "nofps", "meta/info.json", json.dumps(info).encode())
    line = one_line(capsys, ["dataset", "info", str(d)])
    assert line.endswith("nofps/meta/info.json: fps: missing"), line
    d = broken_copy(dataset, tmp_path / "badjson", "meta/info.json", b'{"fps": 30,')
    line = one_line(capsys, ["dataset", "info", str(d)])
    assert "badjson/meta/info.json" in line and "not valid JSON" in line
    info = json.loads((dataset / "meta" / "info.json").read_text())
    info["fps"] = "thirty"
    d = broken_copy(dataset, tmp_path / "strfps", "meta/info.json", json.dumps(info).encode())
    assert "strfps/meta/info.json: fps: 'thirty'" in one_line(capsys, ["dataset", "info", str(d)])


def test_dataset_info_with_a_corrupt_parquet(dataset, tmp_path, capsys):
    rel = "meta/episodes/chunk-000/file-000.parquet"
    d = broken_copy(dataset, tmp_path / "trunc", rel, keep=100)
    line = one_line(capsys, ["dataset", "info", str(d)])
    assert rel in line and "parquet" in line
    d = broken_copy(dataset, tmp_path / "tasks", "meta/tasks.parquet", b"")
    assert "meta/tasks.parquet" in one_line(capsys, ["dataset", "info", str(d)])


# ------------------------------------------------------------------------------------ serve / probe
def _broken_checkpoints(checkpoint: Path, tmp_path: Path) -> list[tuple[Path, str]]:
    size = (checkpoint / "model.safetensors").stat().st_size
    cfg = json.loads((checkpoint / "config.json").read_text())
    typo = json.loads(json.dumps(cfg))
    typo["config"]["vision"]["patch_szie"] = typo["config"]["vision"].pop("patch_size")
    missing = json.loads(json.dumps(cfg))
    del missing["config"]["name"]
    return [
        (broken_copy(checkpoint, tmp_path / "zero", "model.safetensors", b""), "model.safetensors: empty"),
        (
            broken_copy(checkpoint, tmp_path / "trunc", "model.safetensors", keep=size // 2),
            "model.safetensors: not a whole safetensors file",
        ),
        (
            broken_copy(checkpoint, tmp_path / "badcfg", "config.json", b'{"format": '),
            "config.json: not valid JSON",
        ),
        (
            broken_copy(checkpoint, tmp_path / "typo", "config.json", json.dumps(typo).encode()),
            "unknown key 'patch_szie' (did you mean 'patch_size'?)",
        ),
        (
            broken_copy(checkpoint, tmp_path / "missing", "config.json", json.dumps(missing).encode()),
            "missing field 'name'",
        ),
        (
            broken_copy(checkpoint, tmp_path / "badtok", "tokenizer.json", b'{"x":'),
            "tokenizer.json: not a readable",
        ),
    ]


@pytest.mark.timeout(180)  # were a broken file accepted, `serve` would serve it until killed
def test_serve_and_probe_on_broken_checkpoint_files(checkpoint, dataset, tmp_path, capsys):
    for d, message in _broken_checkpoints(checkpoint, tmp_path):
        for argv in (["serve", str(d), "--port", "0"], ["probe", str(d), "--data", str(dataset)]):
            line = one_line(capsys, argv)
            assert str(d) in line and message in line, (argv, line)


# ----------------------------------------------------------------------------------------- flags
def test_train_refuses_a_zero_batch_and_a_nan_learning_rate(capsys):
    line = one_line(capsys, ["train", "demo", "--batch-size", "0", "--dry-run"])
    assert "batch_size" in line and "0" in line
    line = one_line(capsys, ["train", "demo", "--optim.lr", "nan", "--dry-run"])
    assert "optim.lr" in line and "finite" in line
    line = one_line(capsys, ["train", "demo", "--optim.lrr", "1e-4", "--dry-run"])
    assert "optim.lrr" in line and "did you mean" in line


# ------------------------------------------------------------------------------------------ resume
def test_resume_falls_back_from_a_truncated_newest_checkpoint(tmp_path, capsys):
    from innon.train.checkpoint import checkpoint_problem, latest_checkpoint
    from tests.train.synth import write_mixed

    data = write_mixed(tmp_path / "data", n_human=2, n_robot=2, frames=8)
    out = tmp_path / "run"
    args = ["train", "demo", "--batch-size", "2", "--data.path", str(data), "--out-dir", str(out),
            "--save-every", "1", "--no-progress", "--no-tensorboard"]  # fmt: skip
    assert main([*args, "--steps", "2"]) == 0
    newest = latest_checkpoint(out / "checkpoints")
    assert newest.name == "step_00000002" and checkpoint_problem(newest) == ""
    weights = newest / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 3])  # e.g. a full disk
    assert "model.safetensors" in checkpoint_problem(newest)
    capsys.readouterr()
    assert main([*args, "--steps", "3", "--resume"]) == 0
    printed = capsys.readouterr().out
    assert "step_00000002 is unusable (model.safetensors: not a whole safetensors file" in printed
    assert "falling back to the previous checkpoint" in printed
    assert "resumed from" in printed and "step_00000001 at step 1" in printed
    assert latest_checkpoint(out / "checkpoints").name == "step_00000003"


def test_serve_and_probe_on_a_run_directory_without_checkpoints(dataset, tmp_path, capsys):
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    run = str(tmp_path / "run")
    assert "no complete checkpoint" in one_line(capsys, ["serve", run, "--port", "0"])
    assert "without a complete checkpoint" in one_line(capsys, ["probe", run, "--data", str(dataset)])
