"""Opening a large mixture: time to open and to the first batch, and RSS per loader worker.

1. Writes a synthetic LeRobot v3 dataset of `--episodes` episodes (default 100k) of `--frames`
   frames (default 30), no video, LeRobot's layout with many episodes per data file (1000), the
   episode table innon's reader uses, tasks, and per-embodiment statistics. Then, each step in a
   fresh process (`MixtureDataset`, H = 50, quantile normalisation, batch 32):
   - first open: builds the dataset's frame cache (reads every data file once);
   - open again (the cache exists) and take the first batch in the process;
   - open and take the first batches through a `torch.utils.data.DataLoader` with `--workers`
     (default 8) forked workers: RSS (VmRSS, and its private part RssAnon) of every worker.
2. `--hours` (default 1000): the same number of episodes made as long as a mixture of that many
   hours at 30 Hz (108 M frames for 1,000 h), its frame cache written directly as a sparse file
   (zeros, no disk used: building it would read 60 GB of data files that are not there), then the
   same open / first batch / workers measurements: what an open costs once the cache exists,
   whatever the number of frames.

    .venv/bin/python benchmarks/loader_scale.py [--episodes 100000] [--frames 30] [--workers 8] [--hours 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from innon.space import layout

EMBODIMENTS = ("human", "g1_inspire")


def write_dataset(root: Path, episodes: int, frames: int | np.ndarray, data_files: bool = True) -> int:
    """A no-video unified dataset with `episodes` episodes; returns its total frames."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from innon.datasets.assembly import _tasks_table, write_embodiment_stats
    from innon.datasets.lerobot import (
        CODEBASE_VERSION,
        _atomic_write_json,
        _fixed_list,
        data_schema,
        info_features,
    )
    from innon.datasets.stats import RunningStats
    from innon.datasets.video import DEFAULT_SPEC

    lengths = np.broadcast_to(np.asarray(frames, np.int64), (episodes,)).copy()
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    total = int(lengths.sum())
    per_file = 1000
    rng = np.random.default_rng(0)
    tasks = [f"task {i}" for i in range(200)]
    task_of = np.arange(episodes) % len(tasks)
    emb_of = (np.arange(episodes) % 5 == 4).astype(int)  # 80 % human
    D = layout.DIM
    for b in range(0, episodes, per_file):
        e = np.arange(b, min(b + per_file, episodes))
        n = int(lengths[e].sum())
        c, f = divmod(b // per_file, 1000)
        ep_idx = np.repeat(e, lengths[e])
        frame = np.arange(n) - np.repeat(starts[e] - starts[e[0]], lengths[e])
        # table: episode rows of this file
        rows = {
            "episode_index": pa.array(e),
            "tasks": pa.array([[tasks[t]] for t in task_of[e]], type=pa.list_(pa.string())),
            "length": pa.array(lengths[e]),
            "data/chunk_index": pa.array(np.full(len(e), c)),
            "data/file_index": pa.array(np.full(len(e), f)),
            "dataset_from_index": pa.array(starts[e]),
            "dataset_to_index": pa.array(starts[e] + lengths[e]),
            "meta/episodes/chunk_index": pa.array(np.full(len(e), c)),
            "meta/episodes/file_index": pa.array(np.full(len(e), f)),
            "embodiment": pa.array([EMBODIMENTS[k] for k in emb_of[e]]),
            "source": pa.array(["synthetic"] * len(e)),
            "instruction": pa.array([tasks[t] for t in task_of[e]]),
            "original_file": pa.array([f"ep{k}" for k in e]),
        }
        path = root / f"meta/episodes/chunk-{c:03d}/file-{f:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(rows), path)
        if not data_files:
            continue
        x = (np.sin(frame[:, None] / 10.0 + np.arange(D)) * 0.3 + ep_idx[:, None] % 7 * 0.01).astype(
            np.float32
        )
        mask = np.ones((n, D), bool)
        mask[np.repeat(emb_of[e] == 0, lengths[e])] &= np.arange(D) < 57  # humans: no grippers
        cols = {
            "observation.state": _fixed_list(x, pa.float32()),
            "observation.state_mask": _fixed_list(mask, pa.bool_()),
            "action": _fixed_list(x + 0.001, pa.float32()),
            "action_mask": _fixed_list(mask, pa.bool_()),
            "observation.keypoints_2d": _fixed_list(np.zeros((n, 24), np.float32), pa.float32()),
            "timestamp": pa.array((frame / 30.0).astype(np.float32)),
            "frame_index": pa.array(frame.astype(np.int64)),
            "episode_index": pa.array(ep_idx),
            "index": pa.array(starts[e[0]] + np.arange(n)),
            "task_index": pa.array(np.repeat(task_of[e], lengths[e])),
        }
        schema = data_schema()
        path = root / f"data/chunk-{c:03d}/file-{f:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table([cols[fl.name] for fl in schema], schema=schema), path)
    pq.write_table(_tasks_table(tasks), root / "meta" / "tasks.parquet")
    emb = {}
    for name in EMBODIMENTS:
        v = rng.normal(0, 0.3, (20000, D))
        emb[name] = {f: RunningStats(D, name=f).update(v) for f in ("observation.state", "action")}
    write_embodiment_stats(root / "meta" / "embodiment_stats.json", emb)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "fps": 30,
        "features": info_features((), 30.0, DEFAULT_SPEC),
        "total_episodes": episodes,
        "total_frames": total,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "robot_type": "mixed",
        "splits": {"train": f"0:{episodes}"},
    }
    _atomic_write_json(root / "meta" / "info.json", info)
    (root / ".innon").mkdir(exist_ok=True)
    return total


def sparse_cache(root: Path) -> Path:
    """The frame cache of `root` as a sparse file of the right size (zeros; no disk used)."""
    from innon.datasets.framestore import RECORD, cache_path, write_header
    from innon.datasets.lerobot import LeRobotDataset

    ds = LeRobotDataset(root)
    path = cache_path(ds)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.truncate(write_header(f, ds.num_frames) + ds.num_frames * RECORD.itemsize)
    return path


CHILD = r"""
import json, os, resource, sys, time, warnings
warnings.filterwarnings("ignore", message="This DataLoader will create")  # 8 workers on 2 cores: on purpose
import torch
torch.set_num_threads(1)
from innon.datasets.loader import LoaderConfig, MixtureDataset
root, workers, progress = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1"
def rss(pid="self"):
    out = {}
    for line in open(f"/proc/{pid}/status"):
        k, v = line.split(":", 1)
        if k in ("VmRSS", "RssAnon", "VmHWM"):
            out[k] = int(v.split()[0]) / 1024
    return out
t = time.perf_counter()
ds = MixtureDataset.from_paths([root], LoaderConfig(action_horizon=50, progress=progress))
opened = time.perf_counter() - t
res = {"open_s": opened, "episodes": int(sum(len(s.lengths) for s in ds.sources)), "frames": len(ds),
       "after_open": rss()}
sampler = ds.sampler(seed=0, samples_per_epoch=32 * max(4, 2 * workers))
if workers == 0:
    t = time.perf_counter()
    batch = torch.utils.data.default_collate([ds[int(i)] for i in sampler.indices(32)])
    res["first_batch_s"] = time.perf_counter() - t
else:
    loader = torch.utils.data.DataLoader(ds, batch_size=32, sampler=sampler, num_workers=workers,
                                         prefetch_factor=2, timeout=600)
    t = time.perf_counter()
    it = iter(loader)
    batch = next(it)
    res["first_batch_s"] = time.perf_counter() - t
    for _ in range(workers):  # every worker has produced a batch
        next(it)
    res["workers"] = [rss(w.pid) for w in it._workers]
assert batch["action"].shape == (32, 50, 59)
res["main"] = rss()
print(json.dumps(res))
"""


def measure(root: Path, workers: int, progress: bool = False) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        [sys.executable, "-c", CHILD, str(root), str(workers), "1" if progress else "0"],
        stdout=subprocess.PIPE,
        env=env,
        check=True,
        text=True,
    )
    return json.loads(r.stdout.strip().splitlines()[-1])


def report(label: str, r: dict) -> None:
    line = (
        f"{label}: open {r['open_s']:6.1f} s, first batch {r['first_batch_s']:5.2f} s; "
        f"main RSS {r['main']['VmRSS']:5.0f} MB (private {r['main']['RssAnon']:4.0f} MB)"
    )
    if "workers" in r:
        w = [x["VmRSS"] for x in r["workers"]]
        a = [x["RssAnon"] for x in r["workers"]]
        line += f"; {len(w)} workers: RSS max {max(w):.0f} MB (private max {max(a):.0f} MB)"
    print(line, flush=True)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100_000)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--workers", type=int, default=8)
    ap.add_argument("--hours", type=float, default=1000.0, help="also a mixture this long (0: skip)")
    ap.add_argument("--root", type=Path, default=None)
    a = ap.parse_args(argv)
    out: dict = {}
    with tempfile.TemporaryDirectory(prefix="innon-bench-open-", dir=a.root) as tmp:
        root = Path(tmp) / "small"
        t = time.perf_counter()
        total = write_dataset(root, a.episodes, a.frames)
        print(
            f"dataset: {a.episodes} episodes x {a.frames} frames = {total} frames ({total / 30 / 3600:.0f} h), "
            f"written in {time.perf_counter() - t:.0f} s; load {os.getloadavg()[0]:.1f}",
            flush=True,
        )
        out["build"] = r = measure(root, 0)
        cache = next((root / ".innon" / "cache").glob("frames-*.npy"))
        size = cache.stat().st_size / 1e6
        report(f"first open (builds the {size:.0f} MB frame cache, {total / r['open_s']:.0f} frames/s)", r)
        out["open"] = r = measure(root, 0)
        report("open again, first batch in the process", r)
        out["workers"] = r = measure(root, a.workers)
        report(f"open again, {a.workers} DataLoader workers", r)
        if a.hours:
            big = Path(tmp) / "big"
            T = int(round(a.hours * 3600 * 30 / a.episodes))
            total = write_dataset(big, a.episodes, T, data_files=False)
            path = sparse_cache(big)
            print(
                f"\n{a.hours:.0f} h mixture: {a.episodes} episodes x {T} frames = {total / 1e6:.0f} M frames, "
                f"frame cache {path.stat().st_size / 1e9:.0f} GB (sparse; written as if built)",
                flush=True,
            )
            out["big_open"] = r = measure(big, 0)
            report("open, first batch in the process", r)
            out["big_workers"] = r = measure(big, a.workers)
            report(f"open, {a.workers} DataLoader workers", r)
    print("targets: a 1,000 h mixture opens in seconds; every one of 8 workers < 2 GB RSS")
    return out


if __name__ == "__main__":
    main()
