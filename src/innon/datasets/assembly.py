"""Episode parts and their assembly into the LeRobot v3 files (see docs/DATASETS.md).

A part (`.innon/parts/slot-XXXXXXXXX/`) is one episode as a worker wrote it: `frames.parquet`,
its videos until they move into place, and `part.json`: the episode's record (length, task,
embodiment, ...), its LeRobot statistics entries for every feature (computed exactly in the
worker, stored as one compressed float64 block) and the mergeable statistics of state and action
with sparse histograms (`stats.SparseStats`; a few KB). Assembly (`finalize`) is one pass over the
parts in slot order that holds only the current block of `chunks_size` episode rows and one dense
histogram per embodiment and feature, so time and memory grow linearly with the episodes
(`benchmarks/assembly.py`: 300k episodes in minutes, well under 4 GB).

The data files (the part's frames plus the assigned `episode_index`, `index`, `task_index`) are
per-episode work: written in the same pass, or by `workers` processes, and kept on reassembly when
their indices did not change. Parts of the former format (`innon.episode_part/1`, JSON
histograms) are still read.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .lerobot import (
    ACTION,
    ACTION_MASK,
    CODEBASE_VERSION,
    DEFAULT_CHUNKS_SIZE,
    EXTRA_EPISODE_COLUMNS,
    HEAD_IMAGE,
    KEYPOINTS,
    MERGED_FEATURES,
    OBS_STATE,
    OBS_STATE_MASK,
    DatasetError,
    EpisodeData,
    _atomic_write_bytes,
    _atomic_write_json,
    _atomic_write_table,
    _fixed_list,
    chunk_file,
    data_path,
    data_schema,
    info_features,
    video_path,
)
from .locks import OwnerLock, remove_temporaries, tmp_pid
from .stats import (
    ENTRY_KEYS,
    LEROBOT_QUANTILES,
    RunningStats,
    SparseStats,
    StatsError,
    discrete_summary,
    exact_summary,
    lerobot_entry,
    merge_groups,
    quantile_key,
    sparse_stats,
    stats_state,
)
from .video import DEFAULT_SPEC, VideoSpec, encode_video

PART_FORMAT = "innon.episode_part/2"
PART_FORMAT_V1 = "innon.episode_part/1"
ASSEMBLED_FILE = "assembled.json"
# Per-episode entries the assembler computes itself (they depend on the assignment).
ASSIGNED_FEATURES = ("episode_index", "index", "task_index")
_QUANTILE_KEYS = tuple(quantile_key(q) for q in LEROBOT_QUANTILES)


# ---------------------------------------------------------------------------------------------- parts
def part_dir(root: Path, slot: int) -> Path:
    return Path(root) / ".innon" / "parts" / f"slot-{slot:09d}"


def part_exists(root, slot: int) -> bool:
    return (part_dir(Path(root), slot) / "part.json").is_file()


def _entry_block(summary: Mapping[str, np.ndarray], frames: int) -> np.ndarray:
    """One feature's LeRobot entry as a float64 vector: ENTRY_KEYS in order, count as [frames]."""
    return np.concatenate(
        [
            np.array([frames], np.float64) if k == "count" else np.asarray(summary[k], np.float64)
            for k in ENTRY_KEYS
        ]
    )


def _image_summary(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel stats of images scaled to [0, 1] on a subsample of frames and pixels (as LeRobot),
    exact: 8-bit pixels have 256 levels, so a bincount per channel gives every statistic."""
    T = frames.shape[0]
    step = max(1, T // 100)
    sub = np.ascontiguousarray(frames[::step, ::4, ::4]).reshape(-1, 3)
    counts = np.stack([np.bincount(sub[:, c], minlength=256) for c in range(3)])
    return discrete_summary(counts, np.arange(256) / 255.0)


def episode_record(ep: EpisodeData, image_keys: Sequence[str]) -> dict[str, Any]:
    """The statistics half of an episode's part.json: exact LeRobot entries of every feature and the
    mergeable (sparse) statistics of state and action. Computed in the (parallel) worker."""
    T = len(ep)
    feats: list[tuple[str, list[int] | None, dict[str, np.ndarray]]] = [
        (OBS_STATE, None, exact_summary(ep.state, ep.state_mask)),
        (ACTION, None, exact_summary(ep.action, ep.action_mask)),
        (OBS_STATE_MASK, None, exact_summary(np.asarray(ep.state_mask, np.float64))),
        (ACTION_MASK, None, exact_summary(np.asarray(ep.action_mask, np.float64))),
        (KEYPOINTS, None, exact_summary(ep.keypoints_2d, np.isfinite(ep.keypoints_2d))),
        ("timestamp", None, exact_summary(np.asarray(ep.timestamps, np.float32))),
        ("frame_index", None, exact_summary(np.arange(T, dtype=np.float64))),
    ]
    for key in image_keys:
        feats.append((key, [3, 1, 1], _image_summary(np.asarray(ep.images[key]))))
    layout = [[name, shape, int(np.size(s["mean"]))] for name, shape, s in feats]
    block = np.concatenate([_entry_block(s, T) for _, _, s in feats]).astype("<f8").tobytes()
    sections: list[list] = [["entries", len(block)]]
    blobs = [block]
    for f, mask in ((OBS_STATE, ep.state_mask), (ACTION, ep.action_mask)):
        raw, head = sparse_stats(getattr(ep, "state" if f == OBS_STATE else "action"), mask, name=f).pack()
        sections.append([f, len(raw), head])
        blobs.append(raw)
    # One zstd frame per part (pyarrow's codec: 3x faster to decompress than zlib, smaller): the
    # assembler decompresses once per episode.
    raw = b"".join(blobs)
    packed = base64.b64encode(_zstd().compress(raw, asbytes=True)).decode("ascii")
    return {"entries": layout, "sections": sections, "codec": "zstd", "size": len(raw), "packed": packed}


def _zstd() -> pa.Codec:
    return pa.Codec("zstd", compression_level=3)


def write_part(
    root,
    slot: int,
    ep: EpisodeData,
    fps: float = 30.0,
    image_keys: Sequence[str] = (HEAD_IMAGE,),
    spec: VideoSpec = DEFAULT_SPEC,
    chunks_size: int = DEFAULT_CHUNKS_SIZE,
    where: str = "",
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write one episode as a part (frames parquet, part.json, videos) and move its videos into place.

    Everything is written inside the temporary folder `slot-XXXXXXXXX.tmp-<pid>` which is renamed
    when complete, so a part exists only when it is complete and a killed writer leaves nothing but
    that folder. The videos then move from the part to their final paths (a rename; if the writer
    dies before that, `finalize` completes the move). Safe to call from worker processes (each slot
    is its own files).
    """
    root = Path(root)
    where = where or ep.original_file or f"slot {slot}"
    ep.validate(where, fps)
    for key in image_keys:
        if key not in ep.images:
            raise DatasetError(where, key, f"missing images (episode has {sorted(ep.images)})")
    final = part_dir(root, slot)
    tmp = final.with_name(final.name + f".tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        for key in image_keys:
            encode_video(tmp / _pending_video(key), ep.images[key], fps=fps, spec=spec)
        pq.write_table(frames_table(ep, fps), tmp / "frames.parquet", compression="snappy")
        meta = part_meta(ep, slot, fps, image_keys, extra)
        (tmp / "part.json").write_text(json.dumps(meta, allow_nan=False))
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    settle_videos(root, slot, image_keys, chunks_size)
    return final


def frames_table(ep: EpisodeData, fps: float = 30.0) -> pa.Table:
    """A part's `frames.parquet`: the per-frame columns that do not depend on the assembly."""
    T = len(ep)
    return pa.table(
        {
            OBS_STATE: _fixed_list(np.asarray(ep.state, np.float32), pa.float32()),
            OBS_STATE_MASK: _fixed_list(np.asarray(ep.state_mask, bool), pa.bool_()),
            ACTION: _fixed_list(np.asarray(ep.action, np.float32), pa.float32()),
            ACTION_MASK: _fixed_list(np.asarray(ep.action_mask, bool), pa.bool_()),
            KEYPOINTS: _fixed_list(np.asarray(ep.keypoints_2d, np.float32), pa.float32()),
            "timestamp": pa.array((np.arange(T) / fps).astype(np.float32)),
            "frame_index": pa.array(np.arange(T, dtype=np.int64)),
        }
    )


def part_meta(
    ep: EpisodeData,
    slot: int,
    fps: float = 30.0,
    image_keys: Sequence[str] = (HEAD_IMAGE,),
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The content of an episode's part.json (what `write_part` writes)."""
    return {
        "format": PART_FORMAT,
        "slot": int(slot),
        "length": len(ep),
        "task": ep.task,
        "embodiment": ep.embodiment,
        "source": ep.source,
        "original_file": ep.original_file,
        "image_keys": list(image_keys),
        "fps": fps,
        **episode_record(ep, image_keys),
        "extra": dict(extra or {}),
    }


def _pending_video(key: str) -> str:
    return f"{key}.mp4"


def settle_videos(root, slot: int, image_keys: Sequence[str], chunks_size: int = DEFAULT_CHUNKS_SIZE) -> None:
    """Move a complete part's videos to their dataset paths (if not done yet); check they exist."""
    root = Path(root)
    chunk, file = chunk_file(slot, chunks_size)
    for key in image_keys:
        pending = part_dir(root, slot) / _pending_video(key)
        target = root / video_path(key, chunk, file)
        if pending.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(pending, target)
        elif not target.is_file():
            raise DatasetError(
                str(part_dir(root, slot)),
                key,
                f"video missing ({target}): remove the part to redo the episode",
            )


def list_parts(root) -> list[int]:
    d = Path(root) / ".innon" / "parts"
    if not d.is_dir():
        return []
    slots = []
    with os.scandir(d) as it:
        for p in it:
            name = p.name
            if name.startswith("slot-") and ".tmp" not in name and name[5:].isdigit():
                slots.append(int(name[5:]))
    # A part exists when its part.json does (the folder is renamed into place complete).
    return sorted(s for s in slots if (d / f"slot-{s:09d}" / "part.json").is_file())


@dataclass
class _Part:
    """What the assembler needs of one part."""

    slot: int
    length: int
    task: str
    embodiment: str
    source: str
    original_file: str
    image_keys: list
    fps: float
    layout: tuple  # ((feature, shape, dim), ...)
    entries: np.ndarray  # float64, the features' ENTRY_KEYS blocks in layout order
    stats: dict[str, SparseStats]


def read_part(root: Path, slot: int) -> _Part:
    """A part's record; any problem is a DatasetError naming the part folder and the field."""
    slot_dir = part_dir(root, slot)
    where = str(slot_dir)
    try:
        meta = json.loads((slot_dir / "part.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(where, "part.json", f"unreadable: {e}") from e
    fmt = meta.get("format") if isinstance(meta, dict) else None
    try:
        if fmt == PART_FORMAT:
            layout = tuple((f, tuple(s) if s else None, int(d)) for f, s, d in meta["entries"])
            if meta["codec"] != "zstd":
                raise ValueError(f"unknown codec {meta['codec']!r}")
            size = int(meta["size"])
            raw = memoryview(_zstd().decompress(base64.b64decode(meta["packed"]), size, asbytes=True))
            pos, stats = 0, {}
            for sec in meta["sections"]:
                chunk = raw[pos : pos + sec[1]]
                if sec[0] == "entries":
                    entries = np.frombuffer(chunk, "<f8")
                else:
                    stats[sec[0]] = SparseStats.unpack(chunk, sec[2], where=f"{where}: {sec[0]}")
                pos += sec[1]
            if pos != len(raw):
                raise ValueError(f"packed data has {len(raw)} bytes, the sections {pos}")
        elif fmt == PART_FORMAT_V1:
            layout, entries = _v1_entries(meta["lerobot_stats"])
            groups = meta["stats"]["groups"]["episode"]
            stats = {f: SparseStats.from_dict(d, where=f"{where}: {f}") for f, d in groups.items()}
        else:
            raise DatasetError(where, "part.json", f"unknown format {fmt!r}")
        part = _Part(
            int(slot),
            int(meta["length"]),
            str(meta["task"]),
            str(meta["embodiment"]),
            str(meta["source"]),
            str(meta["original_file"]),
            list(meta["image_keys"]),
            float(meta["fps"]),
            layout,
            entries,
            stats,
        )
    except DatasetError:
        raise
    except (KeyError, TypeError, ValueError, zlib.error, StatsError, pa.ArrowException) as e:
        raise DatasetError(where, "part.json", f"malformed ({type(e).__name__}: {e})") from e
    if len(entries) != sum(9 * d + 1 for _, _, d in layout):
        raise DatasetError(where, "part.json", f"entries hold {len(entries)} values, the layout needs more")
    for f in MERGED_FEATURES:
        if f not in stats:
            raise DatasetError(where, "part.json", f"no mergeable statistics for {f}")
    return part


def _v1_entries(lerobot_stats: Mapping[str, Mapping[str, list]]) -> tuple[tuple, np.ndarray]:
    layout, blocks = [], []
    for f, e in lerobot_stats.items():
        shape = np.shape(e["mean"])
        layout.append((f, tuple(shape) if len(shape) > 1 else None, int(np.prod(shape))))
        blocks.append(np.concatenate([np.asarray(e[k], np.float64).reshape(-1) for k in ENTRY_KEYS]))
    return tuple(layout), np.concatenate(blocks)


# ---------------------------------------------------------------------------------------------- tables
def _nested(values: np.ndarray, base: pa.DataType) -> pa.Array:
    """(B, *shape) -> B nested lists, one level per axis of shape (LeRobot's list<...<double>>)."""
    arr: pa.Array = pa.array(np.ascontiguousarray(values).reshape(-1), type=base)
    for n in reversed(values.shape[1:]):
        arr = pa.ListArray.from_arrays(pa.array(np.arange(0, len(arr) + 1, n, dtype=np.int32)), arr)
    return arr


def _tasks_table(tasks: list[str]) -> pa.Table:
    # pandas metadata as LeRobot writes it (task is the DataFrame index), so pd.read_parquet gives
    # LeRobot the task-indexed frame it expects.
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.3.3",
    }
    schema = pa.schema(
        [pa.field("task_index", pa.int64()), pa.field("task", pa.string())],
        metadata={b"pandas": json.dumps(pandas_meta).encode()},
    )
    return pa.table({"task_index": np.arange(len(tasks), dtype=np.int64), "task": tasks}, schema=schema)


def _assigned_entries(ep_idx: np.ndarray, offset: np.ndarray, task: np.ndarray, T: np.ndarray) -> dict:
    """Entries of episode_index, index and task_index per episode, (B, 10) each, in closed form
    (constants, and the range offset .. offset + T - 1 with numpy's linear quantiles)."""
    Tf = T.astype(np.float64)

    def const(c):
        c = c.astype(np.float64)
        return {"min": c, "max": c, "mean": c, "std": np.zeros_like(c), **{k: c for k in _QUANTILE_KEYS}}

    o = offset.astype(np.float64)
    last = Tf - 1
    rng = {
        "min": o,
        "max": o + last,
        "mean": o + last / 2,
        "std": np.sqrt((Tf * Tf - 1) / 12),
        **{quantile_key(q): o + q * last for q in LEROBOT_QUANTILES},
    }
    out = {}
    for name, s in (("episode_index", const(ep_idx)), ("index", rng), ("task_index", const(task))):
        out[name] = {k: (Tf if k == "count" else s[k])[:, None] for k in ENTRY_KEYS}
    return out


class _EntryAggregate:
    """LeRobot's aggregation of per-episode entries (count-weighted means and quantiles, pooled
    variance, min/max) over all episodes, streamed block by block (blocks merged as Chan et al.)."""

    def __init__(self) -> None:
        self.n = 0.0
        self.mean = self.m2 = self.qsum = self.min = self.max = None

    def add(self, entries: Mapping[str, np.ndarray]) -> None:
        n = entries["count"][:, 0]
        nb = float(n.sum())
        w = (n / nb)[:, None]
        mean_i, var_i = entries["mean"], entries["std"] ** 2
        mb = (w * mean_i).sum(0)
        m2b = nb * (w * (var_i + (mean_i - mb) ** 2)).sum(0)
        qs = np.stack([(n[:, None] * entries[k]).sum(0) for k in _QUANTILE_KEYS])
        if self.mean is None:
            self.n, self.mean, self.m2, self.qsum = nb, mb, m2b, qs
            self.min, self.max = entries["min"].min(0), entries["max"].max(0)
            return
        n_all = self.n + nb
        delta = mb - self.mean
        self.mean = self.mean + delta * (nb / n_all)
        self.m2 = self.m2 + m2b + delta**2 * (self.n * nb / n_all)
        self.qsum = self.qsum + qs
        self.min = np.minimum(self.min, entries["min"].min(0))
        self.max = np.maximum(self.max, entries["max"].max(0))
        self.n = n_all

    def entry(self, shape: tuple | None) -> dict[str, list]:
        def shaped(v):
            return np.asarray(v).reshape(shape).tolist() if shape else np.asarray(v).tolist()

        out = {
            "min": shaped(self.min),
            "max": shaped(self.max),
            "mean": shaped(self.mean),
            "std": shaped(np.sqrt(np.maximum(self.m2 / self.n, 0))),
            "count": [int(self.n)],
        }
        for k, row in zip(_QUANTILE_KEYS, self.qsum):
            out[k] = shaped(row / self.n)
        return out


class _EpisodeBlock:
    """The rows of one episode-table file, kept as columns until written."""

    def __init__(self, image_keys: Sequence[str], fps: float, layout: tuple):
        self.image_keys, self.fps, self.layout = list(image_keys), fps, layout
        self.cols: dict[str, list] = {}
        self.entries: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self.entries)

    def add(self, part: _Part, ep_idx: int, offset: int, task_index: int, chunks_size: int) -> None:
        chunk, file = chunk_file(part.slot, chunks_size)
        c = self.cols
        for k, v in (
            ("slot", part.slot),
            ("episode_index", ep_idx),
            ("task", part.task),
            ("task_index", task_index),
            ("length", part.length),
            ("chunk", chunk),
            ("file", file),
            ("offset", offset),
            ("embodiment", part.embodiment),
            ("source", part.source),
            ("original_file", part.original_file),
        ):
            c.setdefault(k, []).append(v)
        self.entries.append(part.entries)

    def table(self, chunks_size: int) -> tuple[pa.Table, dict[str, dict[str, np.ndarray]]]:
        """The episode table of these rows, and every feature's entries as (B, ...) arrays."""
        c = {k: np.asarray(v) for k, v in self.cols.items() if k not in ("task", *EXTRA_EPISODE_COLUMNS)}
        T, offset = c["length"].astype(np.int64), c["offset"].astype(np.int64)
        ent = np.stack(self.entries)
        feats: dict[str, dict[str, np.ndarray]] = {}
        shapes: dict[str, tuple | None] = {}
        pos = 0
        for name, shape, d in self.layout:
            feats[name] = {}
            for k in ENTRY_KEYS:
                n = 1 if k == "count" else d
                feats[name][k] = ent[:, pos : pos + n]
                pos += n
            shapes[name] = shape
        feats.update(_assigned_entries(c["episode_index"], offset, c["task_index"], T))
        arrays: dict[str, pa.Array] = {
            "episode_index": pa.array(c["episode_index"].astype(np.int64)),
            "tasks": pa.array([[t] for t in self.cols["task"]], type=pa.list_(pa.string())),
            "length": pa.array(T),
            "data/chunk_index": pa.array(c["chunk"].astype(np.int64)),
            "data/file_index": pa.array(c["file"].astype(np.int64)),
            "dataset_from_index": pa.array(offset),
            "dataset_to_index": pa.array(offset + T),
        }
        for key in self.image_keys:
            arrays[f"videos/{key}/chunk_index"] = pa.array(c["chunk"].astype(np.int64))
            arrays[f"videos/{key}/file_index"] = pa.array(c["file"].astype(np.int64))
            arrays[f"videos/{key}/from_timestamp"] = pa.array(np.zeros(len(T)))
            arrays[f"videos/{key}/to_timestamp"] = pa.array(T / self.fps)
        for name, keys in feats.items():
            shape = shapes.get(name)
            for k in ENTRY_KEYS:
                v = keys[k]
                if k == "count":
                    arrays[f"stats/{name}/{k}"] = _nested(v.astype(np.int64), pa.int64())
                else:
                    arrays[f"stats/{name}/{k}"] = _nested(
                        v.reshape(len(v), *(shape or v.shape[1:])), pa.float64()
                    )
        meta_chunk, meta_file = chunk_file(c["episode_index"][0] // chunks_size, chunks_size)
        arrays["meta/episodes/chunk_index"] = pa.array(np.full(len(T), meta_chunk, np.int64))
        arrays["meta/episodes/file_index"] = pa.array(np.full(len(T), meta_file, np.int64))
        for k in EXTRA_EPISODE_COLUMNS:
            src = "task" if k == "instruction" else k
            arrays[k] = pa.array(self.cols[src], type=pa.string())
        return pa.table(arrays), feats


# ---------------------------------------------------------------------------------------------- data
def _data_file_current(root: Path, slot: int, chunks_size: int, assigned: dict) -> bool:
    """Whether slot's data file was written with these indices (then it is identical: keep it)."""
    rel = data_path(*chunk_file(slot, chunks_size))
    marker = part_dir(root, slot) / "assigned.json"
    try:
        return (root / rel).is_file() and json.loads(marker.read_text()) == assigned
    except (OSError, ValueError):
        return False


def write_data_file(
    root, slot: int, length: int, assigned: dict, chunks_size: int = DEFAULT_CHUNKS_SIZE
) -> None:
    """Slot's data file: the part's frames plus its assigned episode_index, index and task_index."""
    root = Path(root)
    rel = data_path(*chunk_file(slot, chunks_size))
    frames = pq.read_table(part_dir(root, slot) / "frames.parquet")
    T = int(length)
    if frames.num_rows != T:
        raise DatasetError(f"slot {slot}", "frames.parquet", f"{frames.num_rows} rows, part says {T}")
    schema = data_schema()
    cols = {name: frames.column(name) for name in frames.column_names}
    ep_idx, offset, task = assigned["episode_index"], assigned["offset"], assigned["task_index"]
    cols["episode_index"] = pa.array(np.full(T, ep_idx, np.int64))
    cols["index"] = pa.array(np.arange(offset, offset + T, dtype=np.int64))
    cols["task_index"] = pa.array(np.full(T, task, np.int64))
    _atomic_write_table(root / rel, pa.table([cols[f.name] for f in schema], schema=schema))
    _atomic_write_bytes(part_dir(root, slot) / "assigned.json", json.dumps(assigned).encode())


def _write_data_files(args: tuple) -> int:
    root, jobs, chunks_size = args
    for slot, length, assigned in jobs:
        write_data_file(root, slot, length, assigned, chunks_size)
    return len(jobs)


def _run_data_jobs(root: Path, jobs: list, chunks_size: int, workers: int, progress: bool) -> None:
    bar = progress_bar(len(jobs), "data files", progress)
    try:
        if workers <= 1 or len(jobs) < 2:
            for j in jobs:
                write_data_file(root, *j[:2], j[2], chunks_size)
                bar.update(1)
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        batches = [jobs[i : i + 64] for i in range(0, len(jobs), 64)]
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for n in pool.map(_write_data_files, [(str(root), b, chunks_size) for b in batches]):
                bar.update(n)
    finally:
        bar.close()


# ---------------------------------------------------------------------------------------------- finalise
def finalize(
    root,
    fps: float = 30.0,
    robot_type: str | None = None,
    spec: VideoSpec = DEFAULT_SPEC,
    chunks_size: int = DEFAULT_CHUNKS_SIZE,
    lock: bool = True,
    workers: int = 1,
    progress: bool = False,
    data_files: bool = True,
) -> dict:
    """Assemble every complete part under `root` into the LeRobot v3 files. Returns info.json's dict.

    Deterministic: depends only on the parts present, not on the order they were written in.
    Runs under `OUT/.innon/finalize.lock` (raises locks.LockHeld while a live process assembles;
    `lock=False` when the caller holds it). Deletes only files an earlier assembly recorded in
    `.innon/assembled.json` (data, videos and episode-table files of slots that lost their part)
    and temporary files of killed assemblies: never a file it did not write. `workers` > 1 writes
    the data files in that many processes; `data_files=False` assembles the meta files only and
    leaves the data files as they are (what `benchmarks/assembly.py` times).
    """
    root = Path(root)
    if lock:
        with finalize_lock(root):
            return finalize(root, fps, robot_type, spec, chunks_size, False, workers, progress, data_files)
    remove_temporaries(assembly_temporaries(root))
    slots = list_parts(root)
    first = read_part(root, slots[0]) if slots else None
    image_keys: list[str] = first.image_keys if first else [HEAD_IMAGE]
    # What this assembly writes; recorded (with the previous record) before writing, so that a
    # killed assembly still knows every file it may have to remove later.
    group = {
        "chunks_size": int(chunks_size),
        "image_keys": list(image_keys),
        "slots": _ranges(slots),
        "episode_tables": (len(slots) + chunks_size - 1) // chunks_size,
    }
    old_groups = _read_assembled(root)
    new_files, old_files = _assembled_paths([group]), _assembled_paths(old_groups)
    _write_assembled(root, _merge_groups([*old_groups, group]))

    tasks: list[str] = []
    task_index: dict[str, int] = {}
    emb_stats: dict[str, dict[str, RunningStats]] = {}
    aggregate: dict[str, _EntryAggregate] = {}
    jobs: list = []
    embodiments: set[str] = set()
    layout = first.layout if first else ()
    block = _EpisodeBlock(image_keys, fps, layout)
    offset = 0
    bar = progress_bar(len(slots), "assemble", progress)

    pending: dict[tuple[str, str], list[SparseStats]] = {}

    def merge_pending() -> None:
        # Batched: one bincount and one exact group merge per embodiment and feature.
        for (e, f), parts in pending.items():
            dst = emb_stats.setdefault(e, {})
            if f not in dst:
                dst[f] = RunningStats(parts[0].dim, parts[0].grid, name=f)
            dst[f].add_all(parts)
        pending.clear()

    def flush() -> None:
        table, feats = block.table(chunks_size)
        start = int(table.column("episode_index")[0].as_py())
        c, f = chunk_file(start // chunks_size, chunks_size)
        _atomic_write_table(root / f"meta/episodes/chunk-{c:03d}/file-{f:03d}.parquet", table)
        for name, keys in feats.items():
            if name not in MERGED_FEATURES:
                aggregate.setdefault(name, _EntryAggregate()).add(keys)

    for ep_idx, slot in enumerate(slots):
        p = first if ep_idx == 0 else read_part(root, slot)
        if p.image_keys != image_keys:
            raise DatasetError(f"slot {slot}", "image_keys", f"{p.image_keys} differs from {image_keys}")
        if abs(p.fps - fps) > 1e-9:
            raise DatasetError(f"slot {slot}", "fps", f"{p.fps} differs from the dataset's {fps}")
        if p.layout != layout:
            raise DatasetError(
                str(part_dir(root, slot)), "part.json", f"statistics layout differs from slot {slots[0]}'s"
            )
        settle_videos(root, slot, image_keys, chunks_size)  # a writer killed before moving them
        if p.task not in task_index:
            task_index[p.task] = len(tasks)
            tasks.append(p.task)
        assigned = {"episode_index": ep_idx, "offset": offset, "task_index": task_index[p.task]}
        if data_files and not _data_file_current(root, slot, chunks_size, assigned):
            if workers > 1:
                jobs.append((slot, p.length, assigned))
            else:
                write_data_file(root, slot, p.length, assigned, chunks_size)
        for f, s in p.stats.items():
            pending.setdefault((p.embodiment, f), []).append(s)
        if ep_idx % 256 == 255:
            merge_pending()
        embodiments.add(p.embodiment)
        block.add(p, ep_idx, offset, task_index[p.task], chunks_size)
        offset += p.length
        if len(block) == chunks_size:
            flush()
            block = _EpisodeBlock(image_keys, fps, layout)
        bar.update(1)
    bar.close()
    merge_pending()
    if len(block):
        flush()
    if jobs:
        _run_data_jobs(root, jobs, chunks_size, workers, progress)
    # Files an earlier assembly wrote for slots that no longer have a part (stale output).
    for rel in sorted(old_files - new_files):
        (root / rel).unlink(missing_ok=True)
    _atomic_write_table(root / "meta" / "tasks.parquet", _tasks_table(tasks))
    # stats.json: state and action exactly (histograms merged over embodiments, in name order);
    # the other features aggregated from the per-episode entries as LeRobot itself aggregates.
    shapes = {name: shape for name, shape, _ in layout}
    stats_json = {name: agg.entry(shapes.get(name)) for name, agg in aggregate.items()}
    emb = dict(sorted(emb_stats.items()))
    if emb:
        merged_all = merge_groups(*({"all": feats} for feats in emb.values()))["all"]
        for feat, rs in merged_all.items():
            stats_json[feat] = lerobot_entry(rs)
    stats_json = {
        k: stats_json[k] for k in [n for n, _, _ in layout] + list(ASSIGNED_FEATURES) if k in stats_json
    }
    _atomic_write_json(root / "meta" / "stats.json", stats_json)
    write_embodiment_stats(root / "meta" / "embodiment_stats.json", emb)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "fps": int(fps) if float(fps).is_integer() else fps,
        "features": info_features(image_keys, fps, spec),
        "total_episodes": len(slots),
        "total_frames": offset,
        "total_tasks": len(tasks),
        "chunks_size": chunks_size,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "robot_type": robot_type or (sorted(embodiments)[0] if len(embodiments) == 1 else "mixed"),
        "splits": {"train": f"0:{len(slots)}"},
    }
    _atomic_write_json(root / "meta" / "info.json", info)
    _write_assembled(root, _merge_groups([group]))
    return info


def write_embodiment_stats(path: Path, emb: Mapping[str, Mapping[str, RunningStats]]) -> None:
    """`meta/embodiment_stats.json`: summaries per embodiment (readable) and the mergeable state
    (histograms compact: `stats.encode_hist`), a few hundred KB per embodiment at most."""
    doc = {
        "format": "innon.embodiment_stats/1",
        "embodiments": {
            e: {f: rs.summary((0.01, 0.10, 0.50, 0.90, 0.99)) for f, rs in feats.items()}
            for e, feats in emb.items()
        },
        "state": stats_state(emb),
    }
    _atomic_write_bytes(path, (json.dumps(doc, allow_nan=False, indent=1) + "\n").encode())


def finalize_lock(root) -> OwnerLock:
    """The lock one assembly of `root` holds (names its owner, heartbeats; broken when the owner is
    gone: a dead pid on this host, or no heartbeat for `locks.STALE_AFTER_S` from another host)."""
    return OwnerLock(Path(root) / ".innon" / "finalize.lock")


# ---------------------------------------------------------------------------------------------- record
def _ranges(slots: Iterable[int]) -> list[list[int]]:
    """Sorted slots as [start, stop) runs: a dense listing of 300k slots is one pair."""
    out: list[list[int]] = []
    for s in sorted(set(int(x) for x in slots)):
        if out and out[-1][1] == s:
            out[-1][1] = s + 1
        else:
            out.append([s, s + 1])
    return out


def _slots_of(group: Mapping[str, Any]) -> list[int]:
    vals = group["slots"]
    if vals and isinstance(vals[0], list):
        return [s for a, b in vals for s in range(a, b)]
    return list(vals)  # the former record: every slot listed


def _merge_groups(groups: list[dict]) -> list[dict]:
    """One record per (chunks_size, image_keys): the union of their slots, the most tables."""
    merged: dict[tuple, dict] = {}
    for g in groups:
        key = (g["chunks_size"], tuple(g["image_keys"]))
        m = merged.setdefault(key, {**g, "slots": set(), "episode_tables": 0})
        m["slots"] |= set(_slots_of(g))
        m["episode_tables"] = max(m["episode_tables"], g["episode_tables"])
    return [{**m, "slots": _ranges(m["slots"])} for m in merged.values()]


def _read_assembled(root: Path) -> list[dict]:
    path = root / ".innon" / ASSEMBLED_FILE
    if not path.is_file():
        return []  # assembled by innon before records existed, or never: nothing to remove
    try:
        groups = json.loads(path.read_text())["groups"]
        for g in groups:
            slots = _slots_of(g)
            ok = all(isinstance(x, int) for x in [g["chunks_size"], g["episode_tables"], *slots])
            # A hand-edited record must not name paths outside the dataset's own folders.
            ok = (
                ok
                and g["chunks_size"] > 0
                and all(isinstance(k, str) and k and "/" not in k and ".." not in k for k in g["image_keys"])
            )
            if not ok:
                raise ValueError(f"bad entry {str(g)[:80]}")
    except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
        raise DatasetError(str(path), "groups", f"unreadable record of assembled files: {e}") from e
    return groups


def _assembled_paths(groups: list[dict]) -> set[str]:
    """Dataset-relative paths of the data, video and episode-table files the groups describe."""
    files: set[str] = set()
    for g in groups:
        cs = g["chunks_size"]
        for s in _slots_of(g):
            c, f = chunk_file(s, cs)
            files.add(data_path(c, f))
            files.update(video_path(k, c, f) for k in g["image_keys"])
        files.update(
            "meta/episodes/chunk-{:03d}/file-{:03d}.parquet".format(*chunk_file(b, cs))
            for b in range(g["episode_tables"])
        )
    return files


def _write_assembled(root: Path, groups: list[dict]) -> None:
    _atomic_write_json(root / ".innon" / ASSEMBLED_FILE, {"format": "innon.assembled/1", "groups": groups})


def assembly_temporaries(root) -> list[Path]:
    """Temporary files of a killed assembly (data, meta, videos, part markers). Only the holder of
    the finalize lock writes there, so the holder may remove them all."""
    root = Path(root)
    found = []
    for folder in ("data", "meta", "videos"):
        if (root / folder).is_dir():
            found += [p for p in (root / folder).rglob(".*.tmp-*") if tmp_pid(p.name) is not None]
    for part in (root / ".innon" / "parts").glob("slot-*/.*.tmp-*"):
        if tmp_pid(part.parent.name) is None and tmp_pid(part.name) is not None:
            found.append(part)
    return sorted(found)


def part_temporaries(root, slots=None) -> list[Path]:
    """Temporary part folders `slot-X.tmp-<pid>` (of the given slots, or all) left by killed writers.
    Only the process converting a slot writes its part, so it may remove these before it starts."""
    d = Path(root) / ".innon" / "parts"
    if not d.is_dir():
        return []
    wanted = None if slots is None else {int(s) for s in slots}
    found = []
    for p in d.glob("slot-*.tmp-*"):
        head = p.name.split(".tmp-")[0]
        if tmp_pid(p.name) is None or not head[5:].isdigit():
            continue
        if wanted is None or int(head[5:]) in wanted:
            found.append(p)
    return sorted(found)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, desc: str, on: bool):
    """A tqdm bar over episodes, or one that does nothing (conversion and assembly share it)."""
    if not on:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep")
