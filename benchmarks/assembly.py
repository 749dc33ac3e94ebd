"""Assembling a dataset's metadata at scale: time and peak memory for 10k / 100k / 300k episodes.

For each size, writes synthetic per-episode parts (no video) the way conversion workers do, then
assembles the meta files (`finalize(..., data_files=False)`: episode tables, tasks, stats.json,
embodiment_stats.json, info.json) in a fresh child process pinned to one core (pyarrow and BLAS
limited to one thread), and prints wall and CPU time, peak RSS (the child's own, from wait4) and
the sizes of the statistics files, so that growth with the number of episodes is visible.

Parts: EgoDex-like episodes (150-300 frames, mean 225 at 30 Hz; 70 % human, 20 % g1_inspire,
10 % gr1_t1; smooth motions with tracking noise around per-episode poses), their part.json
computed by the writer's own `part_meta` (exact per-episode entries, sparse state/action
histograms). `--pool` distinct episodes are computed and reused cyclically (each part keeps its
own slot, file and task), because computing 300k records costs the benchmark ~40 min of CPU; the
assembly does the same work for every part either way. What the reuse does change is how many
histogram bins the merged statistics occupy, so the statistics sizes at 100k/300k are those of
`--pool` distinct episodes; the upper bound (every bin of every dimension occupied) is printed
too. Frames (`frames.parquet`) are hard links to one file per length: the metadata assembly never
reads them. At the smallest size the data files are written as well (`--data-files-at`), which
gives the per-episode cost of that (parallel, per-episode) phase.

    .venv/bin/python benchmarks/assembly.py [--sizes 10000,100000,300000] [--pool 20000] [--root DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from innon.datasets.assembly import frames_table, part_dir, part_meta
from innon.datasets.lerobot import EpisodeData
from innon.space import layout

EMBODIMENTS = (("human", 0.7), ("g1_inspire", 0.2), ("gr1_t1", 0.1))
LENGTHS = (150, 180, 210, 240, 270, 300)


def synthetic_episode(k: int, T: int, embodiment: str, rng: np.random.Generator) -> EpisodeData:
    """Smooth motions (a few sines per dimension) around per-episode poses, 0.5 mm tracking noise;
    action[t] = state[t + 1] as the converters write it; grippers invalid for humans, fingertips
    invalid for the parallel-gripper robot; keypoints partly not visible (NaN)."""
    D = layout.DIM
    base, amp = np.zeros(D), np.zeros(D)
    for s in layout.SLOTS:
        n = s.size
        if s.name.endswith("position"):
            base[s.slice] = rng.uniform(-0.3, 0.3, n) + (0.0, 0.3, 1.2)
            amp[s.slice] = rng.uniform(0.02, 0.15, n)
        elif "rotation" in s.name:
            base[s.slice], amp[s.slice] = rng.uniform(-0.8, 0.8, n), rng.uniform(0.05, 0.3, n)
        elif "fingertips" in s.name:
            base[s.slice] = rng.uniform(0.03, 0.12, n) * rng.choice([-1, 1], n)
            amp[s.slice] = rng.uniform(0.005, 0.03, n)
        else:
            base[s.slice], amp[s.slice] = 0.04, 0.02
    t = np.arange(T + 1)[:, None] / 30.0
    f, ph = rng.uniform(0.1, 0.8, D), rng.uniform(0, 2 * np.pi, D)
    x = base + amp * np.sin(2 * np.pi * f * t + ph) + rng.normal(0, 5e-4, (T + 1, D))
    x = x.astype(np.float32)
    mask = np.ones((T + 1, D), bool)
    if embodiment == "human":
        mask[:, 57:59] = False
    elif embodiment == "gr1_t1":
        mask[:, 27:57] = False
    kp = rng.uniform(0, 240, (T, 24)).astype(np.float32)
    kp[rng.random((T, 24)) < 0.1] = np.nan
    return EpisodeData(
        state=x[:-1],
        state_mask=mask[:-1],
        action=x[1:],
        action_mask=mask[1:],
        keypoints_2d=kp,
        timestamps=np.arange(T) / 30.0,
        task=f"task {k % 200}",
        embodiment=embodiment,
        source="synthetic",
        original_file=f"ep{k}",
    )


def pool_records(n: int, seed: int = 0) -> list[tuple[int, str]]:
    """n distinct part records as (length, JSON text without slot and original_file)."""
    rng = np.random.default_rng(seed)
    names, weights = zip(*EMBODIMENTS)
    out = []
    for j in range(n):
        T = int(LENGTHS[j % len(LENGTHS)])
        ep = synthetic_episode(j, T, str(rng.choice(names, p=weights)), rng)
        meta = part_meta(ep, 0, 30.0, image_keys=())
        del meta["slot"], meta["original_file"]
        out.append((T, json.dumps(meta, allow_nan=False)))
    return out


def write_parts(root: Path, n: int, pool: list[tuple[int, str]]) -> None:
    """n parts under root (as `write_part` lays them out: temporary folder renamed complete)."""
    templates = {}
    for T in LENGTHS:
        path = root / ".bench" / f"frames-{T}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        import pyarrow.parquet as pq

        z = np.zeros((T, layout.DIM), np.float32)
        ep = EpisodeData(z, z > 0, z, z > 0, np.zeros((T, 24), np.float32), np.arange(T) / 30.0, task="t")
        pq.write_table(frames_table(ep), path, compression="snappy")
        templates[T] = path
    (root / ".innon" / "parts").mkdir(parents=True, exist_ok=True)
    for k in range(n):
        T, text = pool[k % len(pool)]
        final = part_dir(root, k)
        tmp = final.with_name(final.name + f".tmp-{os.getpid()}")
        tmp.mkdir()
        os.link(templates[T], tmp / "frames.parquet")
        (tmp / "part.json").write_text(f'{{"slot": {k}, "original_file": "ep{k:07d}", ' + text[1:])
        os.replace(tmp, final)


CHILD = """
import json, os, sys, time
import pyarrow as pa
pa.set_cpu_count(1); pa.set_io_thread_count(1)
from innon.datasets.assembly import finalize
t, c = time.perf_counter(), time.process_time()
info = finalize(sys.argv[1], data_files=sys.argv[2] == "1")
print(json.dumps({"wall": time.perf_counter() - t, "cpu": time.process_time() - c,
                  "episodes": info["total_episodes"], "frames": info["total_frames"]}))
"""


def assemble(root: Path, data_files: bool, cpu: int) -> dict:
    """finalize() in a fresh process on one core; its own peak RSS from wait4."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(root), "1" if data_files else "0"],
        stdout=subprocess.PIPE,
        env=env,
        preexec_fn=lambda: os.sched_setaffinity(0, {cpu}),
    )
    out = p.stdout.read()
    _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode:
        raise SystemExit(f"assembly of {root} failed (exit {p.returncode})")
    return {**json.loads(out), "peak_rss_mb": usage.ru_maxrss / 1024}


def stats_sizes(root: Path) -> dict:
    doc = json.loads((root / "meta" / "embodiment_stats.json").read_text())
    per = {}
    for e in doc["embodiments"]:
        one = {"embodiments": {e: doc["embodiments"][e]}, "state": {"groups": {e: doc["state"]["groups"][e]}}}
        bins = sum(f["hist"]["nonzero"] for f in doc["state"]["groups"][e].values())
        per[e] = (len(json.dumps(one, indent=1)), bins)
    tables = sum(p.stat().st_size for p in (root / "meta" / "episodes").rglob("*.parquet"))
    return {
        "embodiment_stats": (root / "meta" / "embodiment_stats.json").stat().st_size,
        "per_embodiment": per,
        "stats_json": (root / "meta" / "stats.json").stat().st_size,
        "episode_tables": tables,
    }


def worst_case_bytes() -> int:
    """Encoded size of one embodiment's state and action histograms with every bin occupied."""
    from innon.datasets.stats import DEFAULT_GRID, encode_hist

    rng = np.random.default_rng(0)
    n = 2 * layout.DIM * DEFAULT_GRID.n_bins
    return len(encode_hist(np.arange(n), rng.poisson(16_000, n), level=9)["data"])


def run(sizes: list[int], pool_n: int, base: Path, data_files_at: int | None, cpu: int) -> list[dict]:
    t = time.perf_counter()
    pool = pool_records(min(pool_n, max(sizes)))
    print(
        f"{len(pool)} distinct part records computed in {time.perf_counter() - t:.0f} s "
        f"({(time.perf_counter() - t) / len(pool) * 1e3:.1f} ms each: the workers' cost per episode)"
    )
    rows = []
    for n in sizes:
        root = base / f"parts-{n}"
        shutil.rmtree(root, ignore_errors=True)
        t = time.perf_counter()
        write_parts(root, n, pool)
        wrote = time.perf_counter() - t
        part_bytes = sum(
            (part_dir(root, k) / "part.json").stat().st_size for k in range(0, n, max(1, n // 1000))
        ) / len(range(0, n, max(1, n // 1000)))
        load = os.getloadavg()[0]
        r = assemble(root, False, cpu)
        sz = stats_sizes(root)
        row = {"episodes": n, "write_s": wrote, "part_json_bytes": part_bytes, "load": load, **r, **sz}
        print(
            f"{n:>7} episodes ({r['frames'] / 30 / 3600:6.0f} h): meta assembly {r['wall']:7.1f} s wall "
            f"{r['cpu']:7.1f} s CPU ({r['cpu'] / n * 1e6:5.0f} us/episode), peak RSS {r['peak_rss_mb']:6.0f} MB; "
            f"part.json {part_bytes / 1e3:.1f} kB; embodiment_stats.json {sz['embodiment_stats'] / 1e6:.2f} MB "
            f"("
            + ", ".join(f"{e} {b / 1e6:.2f} MB, {k} bins" for e, (b, k) in sz["per_embodiment"].items())
            + f"); stats.json {sz['stats_json'] / 1e3:.0f} kB; episode tables {sz['episode_tables'] / 1e6:.0f} MB; "
            f"load {load:.1f} (parts written in {wrote:.0f} s)"
        )
        if data_files_at == n:
            d = assemble(root, True, cpu)
            row["with_data_files"] = d
            print(
                f"{'':>7} + writing all {n} data files: {d['wall']:7.1f} s wall {d['cpu']:7.1f} s CPU "
                f"({(d['cpu'] - r['cpu']) / n * 1e3:.2f} ms/episode more, per-episode work that "
                f"`workers` processes share), peak RSS {d['peak_rss_mb']:.0f} MB"
            )
        rows.append(row)
        shutil.rmtree(root, ignore_errors=True)
    if len(rows) > 1:
        per = [r["cpu"] / r["episodes"] * 1e6 for r in rows]
        print("CPU per episode: " + " -> ".join(f"{p:.0f} us" for p in per) + " (flat = linear growth)")
    print(
        f"upper bound for one embodiment's histograms, every bin of all {2 * layout.DIM} dimensions "
        f"occupied: {worst_case_bytes() / 1e6:.2f} MB"
    )
    print("targets: <= 600 s and <= 4 GB at 300k episodes on one core; <= 1 MB of statistics per embodiment")
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10000,100000,300000")
    ap.add_argument("--pool", type=int, default=20000, help="distinct episodes computed (reused cyclically)")
    ap.add_argument("--root", type=Path, default=None, help="where to write the parts (default: a temp dir)")
    ap.add_argument(
        "--data-files-at",
        type=int,
        default=None,
        help="size that also writes data files (default: the smallest)",
    )
    ap.add_argument("--cpu", type=int, default=None, help="core to pin the assembly to (default: the last)")
    a = ap.parse_args(argv)
    sizes = sorted(int(s) for s in a.sizes.split(","))
    cpu = a.cpu if a.cpu is not None else max(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory(prefix="innon-bench-assembly-", dir=a.root) as tmp:
        data_at = sizes[0] if a.data_files_at is None else a.data_files_at  # 0: never
        return run(sizes, a.pool, Path(tmp), data_at, cpu)


if __name__ == "__main__":
    main()
