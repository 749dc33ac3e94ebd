"""The multi-node launch of the `pretrain` recipe: two torchrun agents (standing in for two nodes, one
process each) meet through c10d rendezvous, train FSDP2 over gloo with the global batch of 160 kept
by gradient accumulation (2 processes x 4 micro-batches x 20), and match one process that
accumulates 8 micro-batches of the same global batch."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from innon.train.checkpoint import latest_checkpoint, load_weights

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
STEPS = 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train_args(data: Path, out: Path) -> list[str]:
    # the pretrain recipe as it is (FSDP2, batch 160, micro-batches of 20, gradient checkpointing),
    # at the tiny model's size, from random weights, on the test's small dataset
    return [
        "train", "pretrain", "--model", "tiny", "--weights.source", "random", "--weights.path", "", "--data.path", str(data),
        "--steps", str(STEPS), "--optim.warmup-steps", "1", "--out-dir", str(out), "--log-every", "1",
        "--no-progress", "--no-tensorboard", "--cpu-threads", "1",
    ]  # fmt: skip


def _losses(out: Path) -> list[float]:
    return [json.loads(line)["loss"] for line in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.timeout(600)
def test_two_nodes_c10d_rendezvous_keep_the_global_batch(mixed_dataset, tmp_path):
    two, one = tmp_path / "two_nodes", tmp_path / "one"
    port = _free_port()
    agents = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "torch.distributed.run",
                "--nnodes",
                "2",
                "--nproc-per-node",
                "1",
                "--rdzv-backend",
                "c10d",
                "--rdzv-endpoint",
                f"127.0.0.1:{port}",
                "--rdzv-id",
                "innon-test",
                "--max-restarts",
                "0",
                "-m",
                "innon.cli",
                *_train_args(mixed_dataset, two),
            ],  # fmt: skip
            env=ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for _node in range(2)
    ]
    logs = []
    try:
        for a in agents:
            out, _ = a.communicate(timeout=480)
            logs.append(out)
    finally:
        for a in agents:
            if a.poll() is None:
                a.kill()
    for a, log in zip(agents, logs):
        assert a.returncode == 0, log[-4000:]
    text = "\n".join(logs)
    assert "global batch 160 = 2 process(es) x 4 micro-batch(es) x 20" in text, text[-4000:]
    assert "done pretrain" in text or "done two_nodes" in text
    # one process, one "GPU": 8 micro-batches of 20 of the same global batch
    p = subprocess.run(
        [sys.executable, "-m", "innon.cli", *_train_args(mixed_dataset, one), "--parallel", "ddp"],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=480,
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "global batch 160 = 1 process(es) x 8 micro-batch(es) x 20" in p.stdout
    assert _losses(one) == pytest.approx(_losses(two), rel=1e-4, abs=1e-5)
    a, b = latest_checkpoint(one / "checkpoints"), latest_checkpoint(two / "checkpoints")
    assert a.name == b.name == f"step_{STEPS:08d}"
    wa, wb = load_weights(a / "model.safetensors"), load_weights(b / "model.safetensors")
    assert wa.keys() == wb.keys()
    assert max(float((wa[k].float() - wb[k].float()).abs().max()) for k in wa) < 1e-5
