"""Training throughput of a CPU recipe (`demo`: tiny Human0; `eval-quick`: mini) against a bare reference step.

1. Trainer: `innon.train.train` on a small rendered-style dataset (real LeRobot files, video
   decoding, normalisation, collate, per-sample noise, clipping, AdamW, logging), steps/s and
   samples/s after a warm-up.
2. Reference, same run: the bare model step on one pre-collated batch held in memory
   (compute_loss + backward + AdamW), so the ratio is the cost of everything around the model.
3. With CUDA: the full `human0` post-training step (batch 10, bf16 autocast, gradient
   checkpointing), peak memory and steps/s. Without a GPU this prints that none was available.

Both CPU measurements use the recipe's `cpu_threads` (1 for `demo` and `eval-quick`).

Run: .venv/bin/python benchmarks/train.py [--recipe eval-quick] [--steps 20] [--batch-size 16]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def bare_reference(model, batch, steps: int) -> float:
    import torch

    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4, betas=(0.9, 0.95))
    model.train()
    for k in range(steps + 2):
        if k == 2:
            t0 = time.perf_counter()
        out = model.compute_loss(batch)
        out["loss"].backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
    return steps / (time.perf_counter() - t0)


def gpu_memory(steps: int) -> str:
    import torch

    if not torch.cuda.is_available():
        return "no GPU available in this run: human0 post-training memory (batch 10, bf16, grad ckpt) not measured"
    from innon.model import Human0, get_config

    dev = torch.device("cuda")
    cfg = get_config("human0")
    model = Human0(cfg).to(dev)
    model.gradient_checkpointing = True
    opt = torch.optim.AdamW(model.parameters(), lr=2.5e-5, betas=(0.9, 0.95), fused=True)
    B, H = 10, cfg.action_horizon
    L = cfg.max_token_len
    batch = {
        "images": torch.rand(B, 1, 3, 224, 224, device=dev) * 2 - 1,
        "image_masks": torch.ones(B, 1, dtype=torch.bool, device=dev),
        "tokens": torch.randint(0, 1000, (B, L), device=dev),
        "token_mask": torch.ones(B, L, dtype=torch.bool, device=dev),
        "state": torch.randn(B, 59, device=dev),
        "state_mask": torch.ones(B, 59, dtype=torch.bool, device=dev),
        "actions": torch.randn(B, H, 59, device=dev),
        "action_mask": torch.ones(B, H, 59, dtype=torch.bool, device=dev),
        "is_human": torch.rand(B, device=dev) < 0.7,
    }
    torch.cuda.reset_peak_memory_stats()
    for k in range(steps + 2):
        if k == 2:
            torch.cuda.synchronize()
            t0 = time.perf_counter()
        with torch.autocast("cuda", dtype=torch.bfloat16):
            loss = model.compute_loss(batch)["loss"]
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        opt.zero_grad(set_to_none=True)
    torch.cuda.synchronize()
    sps = steps / (time.perf_counter() - t0)
    peak = torch.cuda.max_memory_allocated() / 2**30
    return (
        f"human0 post-training step on {torch.cuda.get_device_name()}: peak {peak:.1f} GiB, {sps:.2f} steps/s"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--recipe", default="demo", help="a CPU recipe: demo (tiny) or eval-quick (mini)")
    ap.add_argument("--no-gpu", action="store_true", help="skip the human0 GPU memory figure")
    args = ap.parse_args()
    import torch
    from tests.train.synth import write_mixed

    from innon.train import resolve, train
    from innon.train.build import build_data, build_model

    with tempfile.TemporaryDirectory() as tmp:
        data = write_mixed(Path(tmp) / "data", n_human=4, n_robot=4, frames=30)
        toks = ["--data.path", str(data), "--batch-size", str(args.batch_size), "--out-dir", f"{tmp}/run",
                "--no-progress", "--no-tensorboard", "--save-every", "1000000", "--log-every", "1"]  # fmt: skip
        recipe = resolve(args.recipe, toks + ["--steps", str(args.steps + 2)])
        # warm-up (first steps allocate), then the measured steps in the same process
        train(recipe.replace(steps=2, out_dir=f"{tmp}/warm"))
        t0 = time.perf_counter()
        res = train(recipe.replace(out_dir=f"{tmp}/run"))
        wall = time.perf_counter() - t0
        trainer_sps = res.steps_per_s
        torch.manual_seed(0)
        model = build_model(recipe)
        td = build_data(recipe, model)
        batch = td.collate([td.dataset[i] for i in td.stream.take(args.batch_size)])
        ref_sps = bare_reference(model, batch, args.steps)
    print(f"{args.recipe} recipe ({recipe.model.name} Human0, batch {args.batch_size}, CPU, "
          f"{torch.get_num_threads()} threads):")  # fmt: skip
    print(f"  trainer         {trainer_sps:6.2f} steps/s  {trainer_sps * args.batch_size:7.1f} samples/s  "
          f"({res.step} steps in {wall:.1f} s incl. start-up)")  # fmt: skip
    print(
        f"  bare model step {ref_sps:6.2f} steps/s  {ref_sps * args.batch_size:7.1f} samples/s  (same batch in memory)"
    )
    print(f"  ratio trainer / bare = {trainer_sps / ref_sps:.2f}")
    if not args.no_gpu:
        print(gpu_memory(5))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
