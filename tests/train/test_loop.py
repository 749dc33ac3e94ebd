"""The training loop through the real CLI: 2-process gloo DDP == 1 process; SIGKILL + --resume ==
uninterrupted; checkpoints are whole Human0 checkpoints with the run's state."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from innon.train.checkpoint import latest_checkpoint, list_checkpoints, load_weights

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _args(data: Path, out: Path, steps: int, batch: int, *extra: str) -> list[str]:
    return [
        "train", "demo", "--steps", str(steps), "--batch-size", str(batch), "--data.path", str(data),
        "--out-dir", str(out), "--log-every", "1", "--no-progress", "--no-tensorboard", *extra,
    ]  # fmt: skip


def _run(args: list[str], nproc: int = 1, timeout: float = 300) -> subprocess.CompletedProcess:
    if nproc == 1:
        cmd = [sys.executable, "-m", "innon.cli", *args]
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}",
               "-m", "innon.cli", *args]  # fmt: skip
    p = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p


def _losses(out: Path) -> list[float]:
    return [json.loads(line)["loss"] for line in (out / "metrics.jsonl").read_text().splitlines()]


def _max_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k].float() - b[k].float()).abs().max()) for k in a)


def test_two_process_ddp_equals_one_process(mixed_dataset, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    _run(_args(mixed_dataset, one, 3, 4))
    _run(_args(mixed_dataset, two, 3, 4), nproc=2)
    l1, l2 = _losses(one), _losses(two)
    assert len(l1) == len(l2) == 3
    assert l1 == pytest.approx(l2, rel=1e-4, abs=1e-5)
    w1 = load_weights(latest_checkpoint(one / "checkpoints") / "model.safetensors")
    w2 = load_weights(latest_checkpoint(two / "checkpoints") / "model.safetensors")
    assert _max_diff(w1, w2) < 1e-5
    # training moved the weights (3 warm-up steps: ~3e-4) far beyond the tolerance
    from innon.model import Human0, get_config

    torch.manual_seed(0)
    assert _max_diff(w1, dict(Human0(get_config("tiny")).state_dict())) > 1e-4


def test_sigkill_then_resume_equals_uninterrupted(mixed_dataset, tmp_path):
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    steps = 8
    ema = ("optim.ema_decay=0.9",)
    _run(_args(mixed_dataset, ref, steps, 4, "--save-every", "2", *ema))
    cmd = [sys.executable, "-m", "innon.cli", *_args(mixed_dataset, cut, steps, 4, "--save-every", "2", *ema)]
    p = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 240
        while not (cut / "checkpoints" / "step_00000004").is_dir():
            assert p.poll() is None, "the run ended before it could be killed"
            assert time.time() < deadline
            time.sleep(0.05)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    finally:
        if p.poll() is None:
            p.kill()
    done = [s for s, _ in list_checkpoints(cut / "checkpoints")]
    assert done and max(done) < steps, f"killed too late: {done}"
    res = _run(_args(mixed_dataset, cut, steps, 4, "--save-every", "2", "--resume", *ema))
    assert "resumed from" in res.stdout
    a = latest_checkpoint(ref / "checkpoints")
    b = latest_checkpoint(cut / "checkpoints")
    assert a.name == b.name == f"step_{steps:08d}"
    for f in ("model.safetensors", "ema.safetensors"):
        assert _max_diff(load_weights(a / f), load_weights(b / f)) == 0.0, f
    sa = torch.load(a / "optimizer.pt", weights_only=False)
    sb = torch.load(b / "optimizer.pt", weights_only=False)
    assert all(torch.equal(sa["state"][k]["exp_avg"], sb["state"][k]["exp_avg"]) for k in sa["state"])
    # the resumed run logged the remaining steps with the same losses
    assert _losses(ref)[-2:] == _losses(cut)[-2:]
    # a trainer checkpoint is a whole Human0 checkpoint: weights, config, normaliser, tokenizer, state
    from innon.datasets.normalize import Normalizer
    from innon.model import Human0

    for f in (
        "model.safetensors",
        "config.json",
        "normalizer.json",
        "recipe.json",
        "optimizer.pt",
        "trainer_state.json",
    ):
        assert (b / f).is_file(), f
    Normalizer.load(b / "normalizer.json")
    m = Human0.from_pretrained(b)
    assert m.cfg.name == "tiny" and m.tokenizer is not None
    assert len(list_checkpoints(cut / "checkpoints")) == 2  # demo keeps the last 2


def test_two_process_fsdp2_matches_one_process_and_resumes(mixed_dataset, tmp_path):
    one, two = tmp_path / "one", tmp_path / "fsdp"
    # the sharded run is extended from 2 to 3 steps: fix the GRL ramp (by default the run's steps)
    ema = ("optim.ema_decay=0.9", "model.discriminator.grl_ramp_steps=3")
    _run(_args(mixed_dataset, one, 3, 4, *ema))
    _run(_args(mixed_dataset, two, 2, 4, "--parallel", "fsdp", *ema), nproc=2)
    assert _losses(one)[:2] == pytest.approx(_losses(two), rel=1e-4, abs=1e-5)
    # resume the sharded run for its third step (full state dicts gathered / re-sharded)
    _run(_args(mixed_dataset, two, 3, 4, "--parallel", "fsdp", "--resume", *ema), nproc=2)
    a, b = latest_checkpoint(one / "checkpoints"), latest_checkpoint(two / "checkpoints")
    assert a.name == b.name == "step_00000003"
    for f in ("model.safetensors", "ema.safetensors"):
        assert _max_diff(load_weights(a / f), load_weights(b / f)) < 1e-5, f
    from innon.model import Human0

    assert Human0.from_pretrained(b).tokenizer is not None  # gathered weights + config + tokenizer
