"""benchmarks/gpu.py: without a GPU it says so and exits 0; with one, a quick run of every part."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu.py"


def test_without_a_gpu_it_says_so_and_exits_0():
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, str(SCRIPT)], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "no CUDA device" in p.stdout


def test_every_part_runs_on_the_cpu_as_the_gpu_would(tmp_path):
    """The script's code path (the real loop, FSDP2 over gloo, the batch search) without a GPU, so
    that it still runs the day one is lent; the CPU numbers are no figures."""
    out = tmp_path / "cpu.json"
    cmd = [sys.executable, str(SCRIPT), "--device", "cpu", "--config", "tiny", "--repeats", "2",
           "--train-steps", "2", "--max-batch", "2", "--budget-s", "120", "--json", str(out)]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["sampling"]["sample_actions_ms"] > 0 and "cuda_graph_ms" not in res["sampling"]
    assert res["posttrain"]["steps_per_s"] > 0 and res["posttrain"]["peak_gb"] is None
    assert res["pretrain_batch"]["largest"] == 2 and res["pretrain_batch"]["exact"]
    assert "peak n/a (CPU)" in p.stdout


@pytest.mark.skipif(
    not __import__("torch").cuda.is_available(), reason="no CUDA device: the GPU figures need one"
)
def test_quick_run_on_a_gpu(tmp_path):
    out = tmp_path / "gpu.json"
    cmd = [sys.executable, str(SCRIPT), "--config", "tiny", "--repeats", "3", "--train-steps", "3",
           "--budget-s", "120", "--json", str(out)]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["sampling"]["cuda_graph_ms"] > 0 and res["posttrain"]["steps_per_s"] > 0
    assert res["pretrain_batch"]["largest"] >= 1
