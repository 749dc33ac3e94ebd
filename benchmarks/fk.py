"""Batched forward kinematics (numpy and torch) against a per-frame Pinocchio loop.

    .venv/bin/python benchmarks/fk.py [--frames 2000] [--assets DIR]

The reference computes only Pinocchio's joint and frame placements per frame
(`forwardKinematics` + `updateFramePlacements`); ours computes the whole 59-d human-centric
vector (head, canonical wrists, fingertips, grippers) for all frames at once. Printed: frames/s
and the ratio (agreement to 1e-6 m / rad is checked in tests/robots/test_fk.py).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import torch

from innon.robots import load_robot
from innon.robots.assets import AssetNotFoundError

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "robots"


def best_of(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def bench(r, frames: int) -> tuple[float, float, float]:
    """Seconds for: the Pinocchio loop, our numpy forward, our torch forward."""
    q = r.random_q(frames, np.random.default_rng(0))
    m, d = r.model, r.model.createData()
    names = [r.config.head.link] + [r.config.hands[s].wrist_link for s in ("left", "right")]
    for s in ("left", "right"):
        if r.config.hands[s].fingertips:
            names += [t.link for t in r.config.hands[s].fingertips.values()]
    fids = [m.getFrameId(n) for n in names]
    out = np.zeros((frames, len(fids), 3))

    def pin_loop():
        for t in range(frames):
            pin.forwardKinematics(m, d, q[t])
            pin.updateFramePlacements(m, d)
            for k, f in enumerate(fids):
                out[t, k] = d.oMf[f].translation

    t_pin = best_of(pin_loop)
    t_np = best_of(lambda: r.forward(q))
    qt = torch.tensor(q)
    t_th = best_of(lambda: r.forward(qt))
    return t_pin, t_np, t_th


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--assets", default=os.environ.get("INNON_ROBOT_ASSETS", str(SHARED)))
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"frames per call: {args.frames}; one CPU thread for torch")
    print(
        f"{'robot':16s} {'pinocchio loop':>16s} {'ours numpy':>14s} {'ratio':>7s} {'ours torch':>14s} {'ratio':>7s}"
    )
    for name in ("innon_humanoid", "g1_inspire", "h1_inspire", "gr1t1_fourier"):
        try:
            r = load_robot(name, assets=args.assets, allow_download=False)
        except AssetNotFoundError:
            print(f"{name:16s} skipped: description not found under {args.assets}")
            continue
        f = args.frames
        t_pin, t_np, t_th = bench(r, f)
        print(
            f"{name:16s} {f / t_pin:12.0f} f/s {f / t_np:10.0f} f/s {t_pin / t_np:6.1f}x "
            f"{f / t_th:10.0f} f/s {t_pin / t_th:6.1f}x"
        )


if __name__ == "__main__":
    main()
