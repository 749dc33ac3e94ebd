"""benchmarks/loader.py at its smallest: the comparison and the encoding sweep still run and print
their rows (the figures are the README's command, not this test's)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "loader.py"
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _run(*args: str) -> str:
    p = subprocess.run(
        [sys.executable, str(SCRIPT), *args], env=ENV, capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p.stdout


def test_the_loader_comparison_runs_every_mode(tmp_path):
    out = _run("--episodes", "2", "--frames", "30", "--samples", "48", "--root", str(tmp_path / "d"))
    assert "GOP 1, fast_decode 1" in out
    for mode in ("eval group=1 224x224", "train group=1 224x224", "train-batch group=1 224x224", "240x320"):
        row = next(line for line in out.splitlines() if mode in line and "ratio" in line)
        assert float(re.search(r"ratio\s+([\d.]+)x", row).group(1)) > 0
    assert "+ batched augmentation on the CPU" in out


def test_the_encoding_sweep_prints_both_tunings():
    out = _run("--gop-sweep", "1")
    assert "fast_decode 1" in out and "fast_decode 0" in out
