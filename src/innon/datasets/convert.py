"""Run a source converter over a folder: sharding, worker processes, resume, skip reports.

Every source lists its episodes in a deterministic sorted order; episode i of that list is slot i
of the output (see innon.datasets.lerobot). Shard I/N converts the slots with i % N == I, so a job
array can share one output folder; the shard that completes last (all N shard reports present)
assembles the dataset's meta files. A rerun skips the slots whose part already exists and produces
byte-identical files. A bad episode never stops the run: it is skipped and listed, with its file
and the reason, in `conversion_summary.json` and the shard's report.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from .common import EpisodeError, SyncConfig
from .lerobot import EpisodeData, finalize, part_dir, part_exists, write_part
from .video import DEFAULT_SPEC, VideoSpec

SUMMARY_FILE = "conversion_summary.json"


@dataclass(frozen=True)
class Item:
    """One source episode: a stable key (relative path, '#k' for the k-th demo of a file) and its files."""

    key: str
    path: str
    extra: tuple = ()


@dataclass(frozen=True)
class ConvertOptions:
    robot_assets: str | None = None
    sync: SyncConfig = field(default_factory=SyncConfig)
    video: VideoSpec = DEFAULT_SPEC
    confidence_threshold: float = 0.5


class Source(Protocol):
    name: str

    def items(self, src: Path) -> list[Item]: ...

    def convert(self, src: Path, item: Item, opts: ConvertOptions) -> tuple[EpisodeData, dict]: ...


def get_source(name: str) -> Source:
    from .sources import SOURCES

    if name not in SOURCES:
        raise ValueError(f"unknown source {name!r}; known: {sorted(SOURCES)}")
    return SOURCES[name]()


def parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must be I/N (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"--shard {text}: need 0 <= I < N")
    return i, n


def _convert_one(args) -> dict:
    source_name, src, out, slot, item, opts = args
    src_p = Path(src)
    file = item.path
    try:
        source = get_source(source_name)
        ep, report = source.convert(src_p, item, opts)
        # Stored relative to SRC, so the output does not depend on where the source is mounted.
        ep.original_file = item.key
        write_part(out, slot, ep, spec=opts.video, where=f"{file} (episode {item.key})", extra=report)
        return {"slot": slot, "key": item.key, "file": file, "status": "ok", **report}
    except Exception as e:  # one bad episode must never stop a 1,000-hour run: skip and report it
        reason = e.reason if isinstance(e, EpisodeError) else f"{type(e).__name__}: {e}"
        return {"slot": slot, "key": item.key, "file": file, "status": "skipped", "reason": reason}


def _shard_dir(out: Path) -> Path:
    return out / ".innon" / "shards"


def convert_dataset(
    source_name: str,
    src,
    out,
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    opts: ConvertOptions = ConvertOptions(),
    progress: bool = True,
    limit: int | None = None,
) -> dict:
    """Convert `src` into the LeRobot v3 dataset `out`. Returns this shard's summary."""
    src, out = Path(src), Path(out)
    if not src.exists():
        raise FileNotFoundError(f"source folder {src} does not exist")
    source = get_source(source_name)
    items = source.items(src)
    if not items:
        raise ValueError(f"{src}: no {source_name} episodes found")
    out.mkdir(parents=True, exist_ok=True)
    manifest = {"format": "innon.convert_manifest/1", "source": source_name, "keys": [it.key for it in items]}
    mpath = out / ".innon" / "manifest.json"
    if mpath.is_file():
        old = json.loads(mpath.read_text())
        if old != manifest:
            raise ValueError(
                f"{out} holds a conversion of a different listing ({old.get('source')}, "
                f"{len(old.get('keys', []))} episodes); use a new output folder"
            )
    else:
        _write_json(mpath, manifest)
    i, n = shard
    # --limit restricts the slots converted, never the listing (a quick look can be resumed in full).
    mine = [k for k in range(len(items) if limit is None else min(limit, len(items))) if k % n == i]
    todo = [k for k in mine if not part_exists(out, k)]
    reused = [k for k in mine if k not in set(todo)]
    args = [(source_name, str(src), str(out), k, items[k], opts) for k in todo]
    results: list[dict] = []
    bar = _progress(len(args), f"convert {source_name} [{i}/{n}]", progress)
    if workers > 1 and len(args) > 1:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers) as pool:
            for r in pool.imap_unordered(_convert_one, args):
                results.append(r)
                bar.update(1)
    else:
        for a in args:
            results.append(_convert_one(a))
            bar.update(1)
    bar.close()
    for k in reused:
        extra = json.loads((part_dir(out, k) / "part.json").read_text()).get("extra", {})
        results.append(
            {"slot": k, "key": items[k].key, "file": items[k].path, "status": "ok", "reused": True, **extra}
        )
    results.sort(key=lambda r: r["slot"])
    for r in results:
        r.pop("reused", None)
    shard_report = {
        "format": "innon.convert_shard/1",
        "source": source_name,
        "shard": [i, n],
        "episodes": len(mine),
        "converted": sum(r["status"] == "ok" for r in results),
        "skipped": [r for r in results if r["status"] == "skipped"],
        "dropped_frames": sum(int(r.get("dropped_frames", 0)) for r in results),
        "resumed": len(reused),
    }
    _write_json(
        _shard_dir(out) / f"shard-{i:05d}-of-{n:05d}.json",
        {k: v for k, v in shard_report.items() if k != "resumed"},
    )
    summary = dict(shard_report)
    summary["finalized"] = _maybe_finalize(out, n, source_name, len(items), opts)
    return summary


def _maybe_finalize(out: Path, n: int, source_name: str, total: int, opts: ConvertOptions) -> bool:
    reports = sorted(_shard_dir(out).glob(f"shard-*-of-{n:05d}.json"))
    if len(reports) < n:
        return False
    lock = out / ".innon" / "finalize.lock"
    try:
        lock.mkdir()
    except FileExistsError:
        return False  # another shard is assembling right now
    try:
        skipped, dropped = [], 0
        for p in reports:
            r = json.loads(p.read_text())
            skipped += r["skipped"]
            dropped += r["dropped_frames"]
        skipped.sort(key=lambda r: r["slot"])
        info = finalize(out, robot_type=None, spec=opts.video)
        # Per-episode notes (dropped frames) are kept in the parts; the summary is deterministic.
        _write_json(
            out / SUMMARY_FILE,
            {
                "format": "innon.conversion_summary/1",
                "source": source_name,
                "source_episodes": total,
                "converted_episodes": info["total_episodes"],
                "frames": info["total_frames"],
                "skipped": [{"file": r["file"], "episode": r["key"], "reason": r["reason"]} for r in skipped],
                "dropped_frames": dropped,
            },
        )
    finally:
        shutil.rmtree(lock, ignore_errors=True)
    return True


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, desc: str, on: bool):
    if not on:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep")


def list_sources() -> Sequence[str]:
    from .sources import SOURCES

    return sorted(SOURCES)
