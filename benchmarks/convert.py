"""Conversion throughput and random frame access, measured against references in the same run.

1. Converted frames per second per core (one worker process: HDF5 read, landmarks -> 59-d state,
   decode, 4:3 crop + area resize, encode, stats, parquet) on an EgoDex-like episode with a
   1920x1080 source video, against plain decoding of the same video to RGB frames.
   Goal: ratio >= 0.7.
2. Random single-frame access of the output encoding (short fixed GOP, no B-frames) against the
   same frames encoded with x264's defaults (GOP 250, B-frames), with an open reader and with a
   fresh open per sample (what a naive loader does).

Run: .venv/bin/python benchmarks/convert.py [--frames 90] [--reads 200]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def textured_frames(n: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    """Moving smooth pattern + fixed fine texture: compresses like camera video, not like noise."""
    rng = np.random.default_rng(seed)
    tex = rng.normal(0, 12, (h // 4, w // 4, 3)).repeat(4, 0).repeat(4, 1)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    out = np.empty((n, h, w, 3), np.uint8)
    for k in range(n):
        base = 110 + 50 * np.sin(xx / 90 + k / 6) + 40 * np.cos(yy / 70 - k / 9)
        out[k] = np.clip(base[..., None] + np.roll(tex, 3 * k, axis=1), 0, 255)
    return out


def decode_rgb(path: Path) -> int:
    from innon.datasets.video import VideoReader

    n = 0
    with VideoReader(path) as r:
        for b in r.iter_blocks(32):
            n += len(b)
    return n


def best_of(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--reads", type=int, default=200)
    ap.add_argument("--assembly-episodes", type=int, default=10)
    args = ap.parse_args()

    import av
    from tests.datasets.convert_fixtures import write_egodex

    from innon.datasets.convert import convert_dataset
    from innon.datasets.lerobot import LeRobotDataset
    from innon.datasets.video import VideoReader, VideoSpec, encode_video

    tmp = Path(tempfile.mkdtemp(prefix="innon-bench-convert-"))
    try:
        n = args.frames
        src = tmp / "src" / "part1" / "task"
        write_egodex(src, "0", n=n, size=(54, 96))  # HDF5 + placeholder video, replaced below
        frames = textured_frames(n, 1080, 1920)
        # The source video as EgoDex ships it: H.264 1080p at 30 fps, x264 defaults.
        with av.open(str(src / "0.mp4"), "w") as c:
            s = c.add_stream("libx264", rate=30, options={"crf": "23", "preset": "medium"})
            s.width, s.height, s.pix_fmt = 1920, 1080, "yuv420p"
            for f in frames:
                c.mux(s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
            c.mux(s.encode(None))
        del frames
        video = src / "0.mp4"

        def convert():
            out = tmp / "out"
            shutil.rmtree(out, ignore_errors=True)
            s = convert_dataset("egodex", tmp / "src", out, workers=1, progress=False)
            assert s["converted"] == 1, s

        # Interleaved, best of 3 each: the machine's load drifts, and both sides should see the same.
        t_decode, t_convert = np.inf, np.inf
        for _ in range(3):
            t_decode = min(t_decode, best_of(lambda: decode_rgb(video), 1))
            t_convert = min(t_convert, best_of(convert, 1))
        out_frames = LeRobotDataset(tmp / "out").num_frames
        dec_fps, conv_fps = n / t_decode, out_frames / t_convert
        print(f"source: 1920x1080 h264, {n} frames (one core; best of 3)")
        print(f"  plain decode to RGB      : {dec_fps:8.1f} frames/s")
        print(f"  full conversion          : {conv_fps:8.1f} frames/s per core ({out_frames} output frames)")
        print(f"  ratio conversion / decode: {conv_fps / dec_fps:8.2f}   (goal >= 0.7)")

        # -- random access of the output encoding vs a default-GOP encoding of the same frames
        ds = LeRobotDataset(tmp / "out")
        small = np.concatenate([ds.video_frames(0)] * 4)[: max(n, 240)]  # a longer clip: GOP matters
        ours = tmp / "ours.mp4"
        encode_video(ours, small)
        default = tmp / "default.mp4"
        with av.open(str(default), "w") as c:
            s = c.add_stream(
                "libx264", rate=30, options={"crf": str(VideoSpec().crf), "preset": VideoSpec().preset}
            )
            s.width, s.height, s.pix_fmt = 320, 240, "yuv420p"
            for f in small:
                c.mux(s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
            c.mux(s.encode(None))
        rng = np.random.default_rng(0)
        idx = rng.integers(0, len(small), args.reads)
        print(f"random single-frame access, 320x240, {len(small)}-frame clip, {args.reads} reads:")
        res = {}
        for name, path in (
            (f"ours (gop {VideoSpec().gop}, no B)", ours),
            ("x264 default (gop 250)", default),
        ):
            with VideoReader(path) as r:
                keyint = int(np.diff(r.info.keyframes).max()) if len(r.info.keyframes) > 1 else len(r)
                t0 = time.perf_counter()
                for i in idx:
                    r.read([i])
                t_open = (time.perf_counter() - t0) / len(idx)
            t0 = time.perf_counter()
            for i in idx[: max(20, len(idx) // 4)]:
                with VideoReader(path) as r:
                    r.read([i])
            t_fresh = (time.perf_counter() - t0) / max(20, len(idx) // 4)
            size = path.stat().st_size / 1024
            res[name] = (t_open, t_fresh)
            print(
                f"  {name:24s}: {1e3 * t_open:6.2f} ms/frame (open reader), {1e3 * t_fresh:6.2f} ms (fresh open), "
                f"max keyframe gap {keyint}, {size:.0f} KiB"
            )
        (a, af), (b, bf) = res.values()
        print(f"  speed-up ours vs default : {b / a:.1f}x (open reader), {bf / af:.1f}x (fresh open)")

        # -- assembling the meta files (finalize) per episode, first time and on a rerun
        from tests.datasets.test_lerobot_format import episode

        from innon.datasets.lerobot import finalize, write_part

        k = args.assembly_episodes
        root = tmp / "assembly"
        for slot in range(k):
            ep = episode(264, f"task {slot % 3}", seed=slot)  # ~9 s, EgoDex's mean episode length
            ep.images = {
                key: np.ascontiguousarray(np.broadcast_to(small[:1], v.shape)) for key, v in ep.images.items()
            }
            write_part(root, slot, ep)
        t_first = best_of(lambda: (shutil.rmtree(root / "data", ignore_errors=True), finalize(root)), 1)
        t_again = best_of(lambda: finalize(root))
        print(f"assembly of meta files ({k} episodes of 264 frames, one process):")
        print(
            f"  first time: {1e3 * t_first / k:6.1f} ms/episode; rerun (data files kept): {1e3 * t_again / k:6.1f} ms/episode"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
