"""Training-loader throughput: samples/s on one core at 240x320 with action chunks, vs a naive baseline.

Writes a unified dataset with the real LeRobot v3 writer (default 16 episodes x 150 frames, the
writer's default video encoding: all-intra GOP 1 with x264's fastdecode tuning; ``--gop 4`` and
``--no-fast-decode`` for the former ones), then draws the same random sample indices (the
mixture sampler's) through

- ``innon``: ``MixtureDataset`` (packet-indexed shared decoder, chunks, normalisation, resize-with-pad
  to 224x224, pi0 augmentation in training mode; the recipes' uint8 images where it does not
  augment per sample);
- ``naive``: the same dataset code, but each sample opens its video with PyAV, seeks to the frame
  (nearest keyframe before it) and decodes forward, as per-sample decoders do;

for uniformly random frames (group=1, evaluation and training transforms) and, when the GOP is
longer than 1, for the sampler's GOP-run option (group=4: 4 consecutive frames of one GOP per draw;
the naive loader gets the same indices, so it reopens the file for each of them),

in the same process, one thread, and prints samples/s (median over 12 alternating slices), the
ratio (median of the slices' paired ratios), and the peak RSS (plus its growth over the
timed run, to show memory stays bounded). Every mode runs at the model's 224x224 output (the row
that counts: it includes the resize-with-pad, ``innon.space.images.image_to_canvas``, which both
loaders share); evaluation runs once more at the stored 240x320 frame (no resize, what LeRobot's
loader returns), for like with like.

Training mode runs twice: ``train`` (pi0 augmentation per sample in the loader, both loaders) and
``train-batch`` (``LoaderConfig(augment_in="batch")``, the recipes' default: both loaders do the
evaluation image work, and the augmentation runs on the collated batch in the train step). For
the latter it prints the loader-side ratio (like with like), the batched augmentation's cost per
sample measured here on the CPU (``augment_batch`` on a (32, 1, 3, 224, 224) batch, parameter
draws included, one thread), and the combined figure (loader + CPU augmentation per sample)
against the naive loader with per-sample augmentation and against the naive loader plus the
same batched augmentation. On a GPU the augmentation runs on the accelerator instead.

    .venv/bin/python benchmarks/loader.py [--episodes 16] [--frames 150] [--samples 600] [--gop G]
        [--no-fast-decode] [--root DIR]
    .venv/bin/python benchmarks/loader.py --gop-sweep 1,2,4,8 [--content VIDEO]  # size / quality / speed
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from innon.datasets.lerobot import HEAD_IMAGE, EpisodeData, LeRobotWriter
from innon.datasets.loader import LoaderConfig, MixtureDataset
from innon.datasets.transforms import augment_batch, augment_params_for
from innon.datasets.video import DEFAULT_SPEC, VideoSpec
from innon.space import layout
from innon.space.images import fit_size, stack_canvases


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _current_rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def scene(T: int, seed: int) -> np.ndarray:
    """A moving textured scene (camera-like content: gradients, edges, moving blobs, sensor noise)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:240, 0:320].astype(np.float32)
    texture = rng.normal(0, 1, (240 // 8, 320 // 8)).repeat(8, 0).repeat(8, 1).astype(np.float32)
    frames = np.empty((T, 240, 320, 3), np.uint8)
    for t in range(T):
        cx, cy = 160 + 80 * np.sin(t / 15 + seed), 120 + 50 * np.cos(t / 11)
        blob = 120 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 800)
        base = 60 + 0.3 * xx + 0.2 * yy + 20 * texture + blob
        noise = rng.normal(0, 3, (240, 320)).astype(np.float32)
        img = np.stack([base + noise, base * 0.8 + 20 + noise, 200 - base * 0.5 + noise], -1)
        frames[t] = np.clip(img, 0, 255).astype(np.uint8)
    return frames


def write(root: Path, episodes: int, frames: int, spec: VideoSpec = DEFAULT_SPEC) -> None:
    if (root / "meta" / "info.json").is_file():
        return
    rng = np.random.default_rng(0)
    with LeRobotWriter(root, fps=30, video_spec=spec) as w:
        for k in range(episodes):
            state = np.cumsum(rng.normal(0, 0.01, (frames, layout.DIM)), 0).astype(np.float32)
            mask = np.ones((frames, layout.DIM), bool)
            w.add_episode(
                EpisodeData(
                    state=state,
                    state_mask=mask,
                    action=np.roll(state, -1, 0),
                    action_mask=mask.copy(),
                    keypoints_2d=np.zeros((frames, 24), np.float32),
                    timestamps=np.arange(frames) / 30.0,
                    images={HEAD_IMAGE: scene(frames, k)},
                    task=f"task {k % 4}",
                    embodiment=("human", "g1_inspire")[k % 2],
                    source="benchmark",
                    original_file=f"ep{k}",
                )
            )


class NaiveDataset(MixtureDataset):
    """The same samples and code, but every image opens its video and seeks (no reuse of anything).

    It gets the same swscale resize to the model's content size as innon's decoder, so the
    comparison isolates the decoding strategy.
    """

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        shapes = {p: self.decoder.index(p) for s in self.sources for v in s.videos.values() for p in v}

        class _Naive:
            def index(self, path):  # frame size only (known from the dataset's info.json)
                return shapes[path]

            def frame(self, path, i, size=None):
                return naive_frame(path, i, size)

        self.decoder = _Naive()


def naive_frame(path: str, i: int, size=None) -> np.ndarray:
    import av

    with av.open(path) as c:
        s = c.streams.video[0]
        s.thread_count = 1
        rate = s.average_rate or s.guessed_rate
        pts = int(round(i / float(rate) / float(s.time_base)))
        c.seek(pts, stream=s, backward=True, any_frame=False)
        for f in c.decode(s):
            if f.pts is not None and f.pts >= pts:
                if size is None:
                    return f.to_ndarray(format="rgb24", threads=1)
                h, w = size
                return f.to_ndarray(width=w, height=h, format="rgb24", interpolation="AREA", threads=1)
    raise RuntimeError(f"{path}: frame {i} not found")


def compare(fast: MixtureDataset, naive: MixtureDataset, indices: np.ndarray, rounds: int = 12):
    """Alternate the two loaders over slices of the same indices (the machine is shared: load
    changes over seconds), and return the median samples/s of each, the median of the per-slice
    ratios (each a pair run back to back, so a change of load moves both of its terms), and
    innon's RSS growth."""
    for i in indices[:20]:  # warm-up (first touches, allocator)
        fast[int(i)]
        naive[int(i)]
    rss0 = _current_rss_mb()
    rates: dict[str, list[float]] = {"innon": [], "naive": []}
    for part in np.array_split(indices, rounds):
        for name, ds in (("innon", fast), ("naive", naive)):
            t = time.perf_counter()
            for i in part:
                x = ds[int(i)]
            rates[name].append(len(part) / (time.perf_counter() - t))
            assert x["action"].shape[0] == ds.config.action_horizon
    ratio = float(np.median(np.asarray(rates["innon"]) / np.asarray(rates["naive"])))
    return float(np.median(rates["innon"])), float(np.median(rates["naive"])), ratio, _current_rss_mb() - rss0


def batch_augment_cost(ds: MixtureDataset, indices: np.ndarray, batch: int = 32, rounds: int = 15) -> float:
    """Seconds per sample of the train step's batched augmentation (parameter draws + one warp and
    colour matrix over a collated (batch, ncam, 3, H, W) batch of the loader's images), CPU."""
    # collated as the training collate does (channels-last canvases stay so: the augmentation
    # pays their transpose to planar, as in training)
    imgs = stack_canvases([stack_canvases([ds[int(i)][k] for k in ds.image_keys]) for i in indices[:batch]])
    wrist = torch.tensor(ds.wrist_cameras)
    cfg = ds.batch_augment
    times = []
    for r in range(rounds + 1):  # the first round warms up
        t = time.perf_counter()
        params = augment_params_for(0, r, range(batch), imgs.shape[1], cfg)
        out = augment_batch(imgs, cfg=cfg, wrist=wrist, params=params)
        times.append((time.perf_counter() - t) / batch)
    assert out.shape == imgs.shape
    return float(np.median(times[1:]))


def source_frames(path: str) -> np.ndarray:
    """The sweep's content: the benchmark scene, or the first 150 frames of a video (e.g. a
    rendered episode of ``make demo``: ``demo_out/videos/human0/language_id_1000000.mp4``)."""
    if not path:
        return scene(150, 3)
    from innon.datasets.video import read_all

    return read_all(path)[:150]


def gop_sweep(
    gops: list[int], crf: int = DEFAULT_SPEC.crf, reads: int = 300, rounds: int = 5, content: str = ""
) -> None:
    """Per GOP, with and without x264's fastdecode tuning: video bytes, PSNR against the source
    frames, and the cost of one random frame (decoded and converted to the 168x224 content size)
    through the indexed decoder and through open + seek + decode, on one episode of the
    benchmark scene (or ``content``'s frames), at the writer's crf."""
    from innon.datasets.decoding import FrameDecoder
    from innon.datasets.video import encode_video, read_all

    frames = source_frames(content)
    idx = np.random.default_rng(0).integers(0, len(frames), reads)
    h, w = fit_size(frames.shape[1], frames.shape[2], 224, 224)
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for g in gops:
            for fast in (True, False):
                path = str(Path(tmp) / f"g{g}_{int(fast)}.mp4")
                encode_video(path, frames, fps=30, spec=VideoSpec(gop=g, crf=crf, fast_decode=fast))
                err = read_all(path).astype(np.float64) - frames
                psnr = 10 * np.log10(255**2 / np.mean(err**2))
                rows.append(((g, fast), path, Path(path).stat().st_size / len(frames), psnr, FrameDecoder()))
        times: dict = {k: {"indexed": [], "open+seek": []} for k, *_ in rows}
        for _ in range(rounds):  # interleaved rounds: the shared machine's load drifts
            for k, path, _, _, dec in rows:
                t = time.perf_counter()
                for i in idx:
                    dec.frame(path, int(i), size=(h, w))
                times[k]["indexed"].append((time.perf_counter() - t) / reads)
                t = time.perf_counter()
                for i in idx[: reads // 3]:
                    naive_frame(path, int(i), (h, w))
                times[k]["open+seek"].append((time.perf_counter() - t) / (reads // 3))
    what = content or "the benchmark scene"
    print(
        f"encoding sweep ({what}, {len(frames)} frames, crf {crf}; ms per random frame, median of {rounds}):"
    )
    for (g, fast), _, size, psnr, _ in rows:
        fast_ms, naive_ms = (float(np.median(times[(g, fast)][k])) * 1e3 for k in ("indexed", "open+seek"))
        print(
            f"  GOP {g:2d} fast_decode {int(fast)}: {size / 1e3:5.2f} kB/frame  PSNR {psnr:5.2f} dB  "
            f"indexed decoder {fast_ms:5.2f} ms  open+seek {naive_ms:5.2f} ms"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--samples", type=int, default=600)
    ap.add_argument("--horizon", type=int, default=50)
    ap.add_argument("--gop", type=int, default=DEFAULT_SPEC.gop, help="GOP of the written videos")
    ap.add_argument("--root", type=Path, default=None, help="dataset folder (written if absent)")
    ap.add_argument(
        "--no-fast-decode", action="store_true", help="write the videos without x264's fastdecode tuning"
    )
    ap.add_argument(
        "--gop-sweep",
        default="",
        help="e.g. 1,2,4,8: only compare encodings (GOP x fast_decode: size, PSNR, speed)",
    )
    ap.add_argument(
        "--content", default="", help="the sweep's frames from this video (default: the benchmark scene)"
    )
    ap.add_argument("--crf", type=int, default=DEFAULT_SPEC.crf, help="x264 crf of the GOP sweep")
    args = ap.parse_args()
    torch.set_num_threads(1)  # per-core figures: one worker = one core
    if args.gop_sweep:
        gop_sweep([int(g) for g in args.gop_sweep.split(",")], args.crf, content=args.content)
        return
    tmp = None
    root = args.root
    if root is None:
        tmp = tempfile.TemporaryDirectory()
        root = Path(tmp.name) / "bench"
    t = time.perf_counter()
    write(root, args.episodes, args.frames, VideoSpec(gop=args.gop, fast_decode=not args.no_fast_decode))
    info = json.loads((root / "meta" / "info.json").read_text())
    gop = info["features"][HEAD_IMAGE]["info"]["video.g"]
    fast = info["features"][HEAD_IMAGE]["info"].get("video.fast_decode", 0)
    mp4 = sum(p.stat().st_size for p in root.rglob("*.mp4"))
    print(
        f"dataset: {info['total_episodes']} episodes, {info['total_frames']} frames at 240x320, GOP {gop}, "
        f"fast_decode {fast}, "
        f"{mp4 / info['total_frames'] / 1e3:.2f} kB/frame of video ({time.perf_counter() - t:.1f} s)"
    )
    results = {}
    train_modes = (("train", "loader"), ("train-batch", "batch"))
    # (mode, where augmentation runs, sampler group, output size): the model's 224x224 first, then
    # the stored 240x320 frame (no resize: what LeRobot's loader returns) for like with like
    stored = (info["features"][HEAD_IMAGE]["shape"][0], info["features"][HEAD_IMAGE]["shape"][1])
    out = (224, 224)
    runs = [
        ("eval", "loader", 1, out),
        *((m, w, 1, out) for m, w in train_modes),
        ("eval", "loader", 1, stored),
    ]
    if gop > 1:
        runs += [("eval", "loader", 4, out), *((m, w, 4, out) for m, w in train_modes)]
    for name, where, group, (h, w) in runs:
        cfg = LoaderConfig(
            action_horizon=args.horizon,
            train=name != "eval",
            normalization="quantile",
            augment_in=where,
            image_height=h,
            image_width=w,
            # the recipes' loader: uint8 canvases (the device scales them) unless it augments per sample
            image_dtype="float32" if (name, where) == ("train", "loader") else "uint8",
        )
        fast = MixtureDataset.from_paths([root], cfg)
        idx = fast.sampler(seed=1, samples_per_epoch=args.samples, group=group).indices(args.samples)
        naive = NaiveDataset(fast.recipe, cfg)
        mode = f"{name} group={group}"
        f_rate, n_rate, ratio, growth = compare(fast, naive, idx)
        results[mode if (h, w) == out else f"{mode} {h}x{w}"] = (f_rate, n_rate, ratio)
        side = " (loader side)" if where == "batch" else ""
        print(
            f"{mode:>21} {h}x{w}: innon {f_rate:7.1f} samples/s   naive {n_rate:7.1f} samples/s   "
            f"ratio {ratio:5.2f}x{side}   RSS growth over the run {growth:+.1f} MB"
        )
        st = fast.decoder.stats
        print(
            f"{'':>21}  decoder: {st['indexed']} videos indexed, {st['decoded'] / max(1, len(idx) + 20):.2f} "
            f"frames decoded per sample, {st['continued']} GOP continuations, {st['fallback']} fallbacks"
        )
        if where == "batch":
            aug = batch_augment_cost(fast, idx)
            both, naive_both = 1 / (1 / f_rate + aug), 1 / (1 / n_rate + aug)
            per_sample = results[f"train group={group}"][1]
            print(
                f"{'':>21}  + batched augmentation on the CPU: {aug * 1e3:.3f} ms/sample (B=32, 1 thread); "
                f"combined innon {both:6.1f} samples/s = {both / per_sample:4.2f}x naive with per-sample "
                f"augmentation, {both / naive_both:4.2f}x naive + the same batched augmentation"
            )
    print(f"peak RSS {_rss_mb():.0f} MB (whole process, dataset arrays and both loaders included)")
    ev, ev_stored = results["eval group=1"], results[f"eval group=1 {stored[0]}x{stored[1]}"]
    print(
        f"innon / naive, evaluation image work: {ev[2]:.2f}x at 224x224, "
        f"{ev_stored[2]:.2f}x at the stored {stored[0]}x{stored[1]}"
    )
    print(f"goal: >= 3x naive and >= 100 samples/s per core; H={args.horizon}, 224x224 output, 1 thread")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
