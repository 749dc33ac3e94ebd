"""The GPU figures a user asks first, in one run that fits 10 minutes on an H100.

    .venv/bin/python benchmarks/gpu.py [--config human0] [--budget-s 540] [--json out.json]

1. Sampling latency of ``human0`` (random weights, bf16, one 224 px camera, a 48-token prompt),
   10 Euler steps at batch 1 with the prefix KV cache: ``sample_actions`` as it is, then
   ``innon.model.sampler.Sampler`` with a CUDA graph, without and with ``torch.compile`` (goal
   < 60 ms on an H100; openpi reports 73-86 ms for pi0 on an RTX 4090).
2. A post-training step of the ``posttrain`` recipe at its batch of 10, through the real training
   loop (fp32 master weights, bf16 autocast, gradient checkpointing, AdamW, EMA, the discriminator,
   batched augmentation) on synthetic samples: peak memory, steps/s, and the projected time of the
   recipe's 30,000 steps.
3. The largest micro-batch per GPU for the ``pretrain`` recipe under FSDP2 (a doubling search, then
   bisection, each a fresh model and two training steps). On one GPU FSDP2 has nothing to shard
   (world size 1): the figure is that of one GPU holding everything; the printed per-sample memory
   gives the rest of the estimate for N GPUs (the weights, gradients, AdamW and EMA states split N
   ways).

Each part stops cleanly at ``--budget-s`` (what was measured is printed) and an out-of-memory
failure is reported as such. Without a CUDA device the script says so and exits 0.

``--device cpu --config tiny --max-batch 2`` runs every part on the CPU (gloo, no CUDA graph, no
compile, no peak memory): not a figure, but the same code path, so that CI keeps it working for the
day a GPU is lent (``tests/test_gpu_benchmark.py``).
"""

from __future__ import annotations

import argparse
import gc
import json
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

CAMERAS, PROMPT, STEPS = 1, 48, 10
DEVICE = "cuda"  # --device cpu: the code path alone (CI)


def _no_gpu() -> bool:
    import torch

    if torch.cuda.is_available():
        return False
    print("no CUDA device: benchmarks/gpu.py measures nothing on the CPU (run it on a GPU machine)")
    return True


def _gib(x: float | None) -> str:
    return "n/a (CPU)" if x is None else f"{x:.1f} GiB"


def _cuda() -> bool:
    return DEVICE == "cuda"


def _sync() -> None:
    if _cuda():
        __import__("torch").cuda.synchronize()


def _batch(cfg, bsz: int, device, seed: int = 0) -> dict:
    import torch

    g = torch.Generator().manual_seed(seed)
    s = cfg.vision.image_size
    vocab = max(cfg.backbone.vocab_size, 2)
    b = {
        "images": torch.rand(bsz, CAMERAS, 3, s, s, generator=g) * 2 - 1,
        "image_masks": torch.ones(bsz, CAMERAS, dtype=torch.bool),
        "tokens": torch.randint(0, vocab, (bsz, PROMPT), generator=g),
        "token_mask": torch.ones(bsz, PROMPT, dtype=torch.bool),
        "state": torch.randn(bsz, cfg.state_dim, generator=g),
        "state_mask": torch.ones(bsz, cfg.state_dim, dtype=torch.bool),
    }
    return {k: v.to(device) for k, v in b.items()}


def _median_ms(fn, repeats: int) -> float:

    fn()
    _sync()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync()
        out.append(time.perf_counter() - t0)
    return statistics.median(out) * 1e3


def _free() -> None:
    import torch

    gc.collect()
    if _cuda():
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()


def sampling(config: str, repeats: int, deadline: float) -> dict:
    import torch

    from innon.model import Human0, get_config
    from innon.model.sampler import Sampler

    cfg = get_config(config, max_token_len=PROMPT)
    torch.manual_seed(0)
    with torch.device(DEVICE):
        model = Human0(cfg).eval()
    model.to(torch.bfloat16)
    b = _batch(cfg, 1, DEVICE)
    noise = torch.randn(1, cfg.action_horizon, cfg.action_dim, device=DEVICE)
    res = {"params": sum(p.numel() for p in model.parameters())}
    res["sample_actions_ms"] = _median_ms(
        lambda: model.sample_actions(b, noise=noise, num_steps=STEPS), repeats
    )
    print(f"  sample_actions (eager, KV cache, SDPA): {res['sample_actions_ms']:.1f} ms")
    if not _cuda():
        return res  # CUDA graphs and their compiled form need the GPU
    graph = Sampler(model, STEPS, cuda_graph=True)
    res["cuda_graph_ms"] = _median_ms(lambda: graph(b, noise), repeats)
    print(f"  Sampler, CUDA graph:                    {res['cuda_graph_ms']:.1f} ms")
    if time.time() < deadline:
        t0 = time.perf_counter()
        compiled = Sampler(model, STEPS, compile=True, cuda_graph=True)
        compiled(b, noise)
        res["compile_s"] = time.perf_counter() - t0
        res["compile_cuda_graph_ms"] = _median_ms(lambda: compiled(b, noise), repeats)
        ref = model.sample_actions(b, noise=noise, num_steps=STEPS)
        res["compiled_max_abs_diff"] = float((compiled(b, noise) - ref).abs().max())
        print(
            f"  Sampler, torch.compile + CUDA graph:    {res['compile_cuda_graph_ms']:.1f} ms "
            f"(compiled in {res['compile_s']:.0f} s; max |diff| vs eager {res['compiled_max_abs_diff']:.2e}, bf16)"
        )
    else:
        print("  torch.compile: skipped (time budget)")
    return res  # the model and its graphs go with this frame (the caller frees the cache)


class _Samples:
    """Synthetic samples in the model's batch layout (the loop's collate stacks them)."""

    def __init__(self, cfg, n: int = 64):
        import torch

        self.cfg, self.n = cfg, n
        self.torch = torch

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        torch, cfg = self.torch, self.cfg
        b = _batch(cfg, 1, "cpu", seed=i)
        h = cfg.action_horizon
        out = {k: v[0] for k, v in b.items()}
        out["image_is_wrist"] = torch.zeros(CAMERAS, dtype=torch.bool)
        out["actions"] = torch.randn(h, cfg.action_dim, generator=torch.Generator().manual_seed(i))
        out["action_mask"] = torch.ones(h, cfg.action_dim, dtype=torch.bool)
        out["is_human"] = torch.tensor(i % 10 < 7)  # ~70 % human, as post-training samples
        return out


class _Stream:
    def __init__(self, n: int):
        self.n, self.pos = n, 0

    def take(self, k: int) -> list[int]:
        out = [(self.pos + j) % self.n for j in range(k)]
        self.pos += k
        return out

    def state_dict(self) -> dict:
        return {"pos": self.pos}

    def load_state_dict(self, s) -> None:
        self.pos = int(s["pos"])


def _collate(samples: list[dict]) -> dict:
    import torch

    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


def _train_steps(recipe_name: str, config: str, overrides: list[str], steps: int, info, out: Path) -> dict:
    """`steps` steps of the real loop on a fresh random model; -> steps/s after the first step, peak GB."""
    import torch

    from innon.datasets.transforms import AugmentConfig
    from innon.train import resolve, train
    from innon.train.build import build_model
    from innon.train.loop import TrainData

    recipe = resolve(
        recipe_name,
        ["--model", config, "--weights.source", "random", "--weights.path", "", "--steps", "30000", "--log-every", "1", "--no-progress",
         "--no-tensorboard", "--out-dir", str(out), "--save-every", "1000000", *overrides],
    )  # fmt: skip
    torch.manual_seed(0)
    with torch.device(DEVICE):
        model = build_model(recipe)
    cfg = model.cfg.replace(max_token_len=PROMPT)
    data = TrainData(
        dataset=_Samples(cfg),
        stream=_Stream(64),
        collate=_collate,
        augment=AugmentConfig() if recipe.data.augment else None,
    )
    _free()
    res = train(recipe, model=model, data=data, info=info, stop_after=steps)
    # the loop logs cumulative steps/s every step: the rate after the first (warm-up) step
    t = [h["step"] / h["steps_per_s"] for h in res.history]
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else res.steps_per_s
    # the loop's peak: from its first step on, with the weights, optimiser and EMA states allocated
    peak = None if res.peak_memory_gb is None else float(res.peak_memory_gb)
    del model, data, res
    _free()
    return {"steps_per_s": rate, "peak_gb": peak, "recipe_steps": recipe.steps}


def _oom_free(fn):
    """fn() or None when it ran out of GPU memory (freed after the exception and its frames are gone)."""
    import torch

    why = None
    try:
        return fn(), None
    except torch.OutOfMemoryError as e:  # (on the CPU, --max-batch bounds the search instead)
        why = str(e).splitlines()[0][:160]
    _free()
    return None, why


def posttrain(config: str, steps: int, info, out: Path) -> dict:
    r, why = _oom_free(lambda: _train_steps("posttrain", config, [], steps, info, out / "posttrain"))
    if r is None:
        print(f"  posttrain step at batch 10: out of GPU memory ({why})")
        return {"oom": why}
    r["projected_h"] = 30_000 / r["steps_per_s"] / 3600
    print(
        f"  posttrain step at batch 10: {r['steps_per_s']:.2f} steps/s, peak {_gib(r['peak_gb'])}; "
        f"30,000 steps projected at {r['projected_h']:.1f} h"
    )
    return r


def largest_batch(config: str, info, out: Path, deadline: float, max_batch: int = 0) -> dict:
    tried: dict[int, dict | None] = {}

    def fits(b: int) -> bool:
        if b in tried:
            return tried[b] is not None
        if max_batch and b > max_batch:
            tried[b] = None
            return False
        over = ["--batch-size", str(b), "--micro-batch-size", str(b), "--parallel", "fsdp"]
        r, _ = _oom_free(lambda: _train_steps("pretrain", config, over, 2, info, out / f"pretrain_b{b}"))
        tried[b] = r
        print(
            f"  pretrain micro-batch {b}: "
            + (f"peak {_gib(r['peak_gb'])}, {r['steps_per_s']:.2f} steps/s" if r else "out of memory")
        )
        return r is not None

    lo, hi, b = 0, None, 1
    while hi is None and time.time() < deadline:
        if fits(b):
            lo, b = b, b * 2
        else:
            hi = b
    while hi is not None and hi - lo > 1 and time.time() < deadline:
        mid = (lo + hi) // 2
        if fits(mid):
            lo = mid
        else:
            hi = mid
    done = {b: r for b, r in tried.items() if r and r["peak_gb"] is not None}
    res: dict = {
        "largest": lo,
        "exact": hi is not None and hi - lo <= 1,
        "tried": {str(k): v for k, v in tried.items()},
    }
    if len(done) >= 2:
        (b0, r0), (b1, r1) = min(done.items()), max(done.items())
        res["gib_per_sample"] = (r1["peak_gb"] - r0["peak_gb"]) / (b1 - b0)
        res["gib_fixed"] = r0["peak_gb"] - b0 * res["gib_per_sample"]
    from innon.model import Human0, get_config

    with __import__("torch").device("meta"):  # the parameter count without allocating
        n = sum(p.numel() for p in Human0(get_config(config)).parameters())
    # fp32 weights, gradients, AdamW's two moments, the EMA copy: what FSDP2 splits N ways on N GPUs
    res["params"], res["gib_states"] = n, n * (4 + 4 + 8 + 4) / 2**30
    print(
        f"  training states of {n / 1e9:.2f} B parameters: {res['gib_states']:.1f} GiB (1/N of it per GPU on N GPUs)"
    )
    bound = "" if res["exact"] else " (a lower bound: the time budget ended the search)"
    print(f"  largest pretrain micro-batch on this GPU (FSDP2, world size 1): {lo}{bound}")
    if "gib_per_sample" in res:
        print(f"    memory: {res['gib_fixed']:.1f} GiB fixed + {res['gib_per_sample']:.2f} GiB per sample")
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="human0", help="model config (tiny: a quick check of the script)")
    ap.add_argument("--budget-s", type=float, default=540.0, help="stop starting new measurements after this")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--train-steps", type=int, default=6)
    ap.add_argument("--skip", nargs="*", default=[], choices=["sampling", "posttrain", "batch"])
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--device", default="cuda", choices=["cuda", "cpu"], help="cpu: the code path alone (CI)")
    ap.add_argument("--max-batch", type=int, default=0, help="stop the batch search above this (0: at OOM)")
    a = ap.parse_args()
    global DEVICE
    DEVICE = a.device
    if DEVICE == "cuda" and _no_gpu():
        return 0
    import torch
    import torch.distributed as tdist

    from innon.train.dist import DistInfo

    if not _cuda() and not a.max_batch:
        ap.error("--device cpu needs --max-batch (nothing runs out of memory to end the search)")
    t_start = time.time()
    deadline = t_start + a.budget_s
    name = torch.cuda.get_device_name() if _cuda() else "CPU (code path only, no figures)"
    print(f"{name}, torch {torch.__version__}, config {a.config}, budget {a.budget_s:.0f} s")
    torch.backends.cuda.matmul.allow_tf32 = True
    torch.backends.cudnn.allow_tf32 = True
    res: dict = {"device": name, "torch": torch.__version__, "config": a.config}
    # FSDP2 needs a process group, of one rank here
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    backend = "nccl" if _cuda() else "gloo"
    tdist.init_process_group(backend, init_method=f"tcp://127.0.0.1:{port}", rank=0, world_size=1)
    info = DistInfo(device=torch.device("cuda:0" if _cuda() else "cpu"))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            if "sampling" not in a.skip:
                print("1. sampling, batch 1, 10 steps, bf16:")
                res["sampling"] = sampling(a.config, a.repeats, deadline)
                _free()
            if "posttrain" not in a.skip and time.time() < deadline:
                print("2. post-training step (recipe posttrain):")
                res["posttrain"] = posttrain(a.config, a.train_steps, info, Path(tmp))
            if "batch" not in a.skip and time.time() < deadline:
                print("3. largest pre-training micro-batch per GPU (recipe pretrain, FSDP2):")
                res["pretrain_batch"] = largest_batch(a.config, info, Path(tmp), deadline, a.max_batch)
    finally:
        tdist.destroy_process_group()
    res["wall_s"] = time.time() - t_start
    print(f"done in {res['wall_s']:.0f} s")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
