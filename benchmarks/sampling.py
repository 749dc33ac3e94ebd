"""Sampling latency of Human0: 10 Euler steps with the prefix KV cache vs recomputing the prefix each step.

    .venv/bin/python benchmarks/sampling.py [--configs tiny small] [--steps 10] [--repeats 5] [--threads 1]

Prints, per config, the median latency of one ``sample_actions`` call (batch 1, one camera at the
config's image size) with the cache (pi0's way) and without it (the reference measured in the same
run), and their ratio. With CUDA available it also times the full ``human0`` config in bf16
(one camera), the paper-scale latency target being < 60 ms for 10 steps on an H100.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from innon.model import Human0, get_config


def _batch(model: Human0, device) -> dict:
    s = model.cfg.vision.image_size
    cfg = model.cfg
    return {
        "images": torch.rand(1, 1, 3, s, s, device=device) * 2 - 1,
        "image_masks": torch.ones(1, 1, dtype=torch.bool, device=device),
        "tokens": torch.randint(0, max(cfg.backbone.vocab_size, 2), (1, cfg.max_token_len), device=device),
        "token_mask": torch.ones(1, cfg.max_token_len, dtype=torch.bool, device=device),
        "state": torch.randn(1, cfg.state_dim, device=device),
        "state_mask": torch.ones(1, cfg.state_dim, dtype=torch.bool, device=device),
    }


def _time(fn, repeats: int, sync) -> float:
    fn()  # warm-up
    sync()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def bench(name: str, steps: int, repeats: int, device: str = "cpu", dtype=torch.float32) -> dict:
    torch.manual_seed(0)
    with torch.device(device):
        model = Human0(get_config(name)).eval().to(dtype)
    b = _batch(model, device)
    noise = torch.randn(1, model.cfg.action_horizon, model.cfg.action_dim, device=device)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    cached = _time(lambda: model.sample_actions(b, noise=noise, num_steps=steps), repeats, sync)
    uncached = _time(
        lambda: model.sample_actions(b, noise=noise, num_steps=steps, use_cache=False), repeats, sync
    )
    params = sum(p.numel() for p in model.parameters())
    return {
        "config": name,
        "device": device,
        "dtype": str(dtype),
        "params": params,
        "cached_s": cached,
        "uncached_s": uncached,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=["tiny", "small"])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    # one thread by default: on a shared 2-core machine OpenMP oversubscription makes timings 10-40x noisier
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (0: torch's default)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    rows = [bench(n, a.steps, a.repeats) for n in a.configs]
    if torch.cuda.is_available():
        rows.append(bench("human0", a.steps, a.repeats, device="cuda", dtype=torch.bfloat16))
    else:
        print("no CUDA device: the human0 bf16 GPU figure (target < 60 ms on an H100) was not measured")
    print(
        f"{'config':8} {'device':6} {'dtype':15} {'params':>12} {'cached ms':>10} {'uncached ms':>12} {'speed-up':>9}"
    )
    for r in rows:
        print(
            f"{r['config']:8} {r['device']:6} {r['dtype']:15} {r['params']:>12,} {r['cached_s'] * 1e3:>10.1f} "
            f"{r['uncached_s'] * 1e3:>12.1f} {r['uncached_s'] / r['cached_s']:>8.2f}x"
        )
    print(
        f"({a.steps} Euler steps, batch 1, one camera, median of {a.repeats}; threads {torch.get_num_threads()})"
    )


if __name__ == "__main__":
    main()
