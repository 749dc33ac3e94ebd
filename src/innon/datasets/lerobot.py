"""The unified dataset on disk: a LeRobot v3 writer and reader (see docs/DATASETS.md).

Layout (LeRobot v3.0, checked against a dataset written by LeRobot 0.6.1 itself)::

    meta/info.json  meta/stats.json  meta/tasks.parquet  meta/episodes/chunk-XXX/file-XXX.parquet
    data/chunk-XXX/file-XXX.parquet  videos/<key>/chunk-XXX/file-XXX.mp4
    meta/embodiment_stats.json       (innon: mergeable masked statistics per embodiment)
    .innon/parts/slot-XXXXXXXXX/     (innon: per-episode parts, the unit of resume and sharding)
    .innon/assembled.json  .innon/finalize.lock   (innon: what assembly wrote; its owner-named lock)

Every episode occupies one "slot" (its position in the converter's sorted list of source episodes,
or the order of `add_episode`): its data file and video files are `chunk-{slot // chunks_size}` /
`file-{slot % chunks_size}`, and LeRobot finds them through the episode table's
`data/chunk_index`, `data/file_index`, `videos/<key>/chunk_index`, ... columns. Slots of
skipped episodes stay empty. Episode indices are then assigned densely in slot order at
finalisation, which makes the output independent of the order in which parallel workers or
shards finish, and a rerun that finds every part produces byte-identical files.

Writing is atomic: a part is written into a temporary folder and renamed; every meta and data
file is written under a temporary name and renamed.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from innon.errors import UserError
from innon.space import DIM, FINGERS, SIDES, SLOTS
from innon.space.keys import ACTION, ACTION_MASK, HEAD_IMAGE, KEYPOINTS, OBS_STATE, OBS_STATE_MASK

from .locks import OwnerLock, owner_alive, remove_temporaries, tmp_pid
from .stats import (
    LEROBOT_QUANTILES,
    RunningStats,
    lerobot_entry,
    load_stats_state,
    merge_groups,
    quantile_key,
    stats_state,
)
from .video import DEFAULT_SPEC, VideoReader, VideoSpec, encode_video

CODEBASE_VERSION = "v3.0"
_HOST = socket.gethostname()
IMAGE_SHAPE = (240, 320, 3)
KEYPOINT_POINTS = ("wrist",) + tuple(f"{f}_tip" for f in FINGERS)
KEYPOINT_DIM = 2 * len(KEYPOINT_POINTS) * 2  # sides x points x (u, v) = 24
PART_FORMAT = "innon.episode_part/1"
EXTRA_EPISODE_COLUMNS = ("embodiment", "source", "instruction", "original_file")
DEFAULT_CHUNKS_SIZE = 1000
MERGED_FEATURES = (OBS_STATE, ACTION)


class DatasetError(UserError, ValueError):
    """Bad episode data or a malformed dataset: names the file/episode and the field."""

    def __init__(self, where: str, field: str, problem: str):
        self.where, self.field, self.problem = where, field, problem
        super().__init__(f"{where}: {field}: {problem}")


def _dim_names() -> list[str]:
    names = []
    for s in SLOTS:
        if "fingertips" in s.name:
            side = s.name.split("_")[0]
            names += [f"{side}_{f}_tip.{a}" for f in FINGERS for a in "xyz"]
        elif s.size == 3:
            names += [f"{s.name}.{a}" for a in "xyz"]
        elif s.size == 6:
            names += [f"{s.name}.{i}" for i in range(6)]
        else:
            names += [s.name]
    assert len(names) == DIM
    return names


STATE_NAMES = _dim_names()
KEYPOINT_NAMES = [f"{side}_{p}.{a}" for side in SIDES for p in KEYPOINT_POINTS for a in "uv"]


@dataclass
class EpisodeData:
    """One episode in the unified space at 30 Hz (T frames).

    keypoints_2d: per side (left, right) wrist + 5 fingertips, (u, v) pixels in the 240x320 head
    image, NaN where not visible. timestamps: seconds from the episode start.
    """

    state: np.ndarray  # (T, 59) float32
    state_mask: np.ndarray  # (T, 59) bool
    action: np.ndarray  # (T, 59) float32
    action_mask: np.ndarray  # (T, 59) bool
    keypoints_2d: np.ndarray  # (T, 24) float32
    timestamps: np.ndarray  # (T,) float64
    images: dict[str, np.ndarray] = field(default_factory=dict)  # key -> (T, 240, 320, 3) uint8
    task: str = ""
    embodiment: str = "human"
    source: str = ""
    original_file: str = ""

    def __len__(self) -> int:
        return int(np.shape(self.state)[0])

    def validate(self, where: str = "episode", fps: float = 30.0) -> None:
        """Check shapes, dtypes, finiteness of valid slots and timestamps; raise DatasetError."""
        T = len(self)
        if T < 1:
            raise DatasetError(where, OBS_STATE, "episode has no frames")
        for name, arr, shape in (
            (OBS_STATE, self.state, (T, DIM)),
            (OBS_STATE_MASK, self.state_mask, (T, DIM)),
            (ACTION, self.action, (T, DIM)),
            (ACTION_MASK, self.action_mask, (T, DIM)),
            (KEYPOINTS, self.keypoints_2d, (T, KEYPOINT_DIM)),
            ("timestamp", self.timestamps, (T,)),
        ):
            if np.shape(arr) != shape:
                raise DatasetError(where, name, f"shape {np.shape(arr)}, expected {shape}")
        for name, arr, mask in (
            (OBS_STATE, self.state, self.state_mask),
            (ACTION, self.action, self.action_mask),
        ):
            bad = np.asarray(mask, bool) & ~np.isfinite(arr)
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise DatasetError(where, name, f"non-finite value in a valid slot (frame {r}, dim {c})")
        ts = np.asarray(self.timestamps, np.float64)
        if not np.isfinite(ts).all():
            raise DatasetError(where, "timestamp", "non-finite timestamps")
        if not np.allclose(ts, np.arange(T) / fps, atol=1e-4):
            raise DatasetError(where, "timestamp", f"timestamps must be frame_index / {fps} (uniform from 0)")
        if not self.task:
            raise DatasetError(where, "task", "empty language instruction")
        for key, img in self.images.items():
            if np.shape(img) != (T, *IMAGE_SHAPE) or np.asarray(img).dtype != np.uint8:
                raise DatasetError(
                    where,
                    key,
                    f"images must be uint8 {(T, *IMAGE_SHAPE)}, got {np.asarray(img).dtype} {np.shape(img)}",
                )


# ---------------------------------------------------------------------------------------------- schema
def _list_type(dtype: pa.DataType, n: int) -> pa.DataType:
    return pa.list_(dtype, n)


_NUMERIC_FEATURES: tuple[tuple[str, str, int, list[str] | None], ...] = (
    (OBS_STATE, "float32", DIM, STATE_NAMES),
    (OBS_STATE_MASK, "bool", DIM, STATE_NAMES),
    (ACTION, "float32", DIM, STATE_NAMES),
    (ACTION_MASK, "bool", DIM, STATE_NAMES),
    (KEYPOINTS, "float32", KEYPOINT_DIM, KEYPOINT_NAMES),
)
_INDEX_FEATURES = (
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
)
_PA = {"float32": pa.float32(), "bool": pa.bool_(), "int64": pa.int64()}


def data_schema() -> pa.Schema:
    """Schema of data/*.parquet with the `huggingface` metadata LeRobot (HF datasets) writes."""
    fields = [pa.field(k, _list_type(_PA[d], n)) for k, d, n, _ in _NUMERIC_FEATURES]
    fields += [pa.field(k, _PA[d]) for k, d in _INDEX_FEATURES]
    hf = {
        k: {"feature": {"dtype": d, "_type": "Value"}, "length": n, "_type": "List"}
        for k, d, n, _ in _NUMERIC_FEATURES
    }
    hf.update({k: {"dtype": d, "_type": "Value"} for k, d in _INDEX_FEATURES})
    meta = {b"huggingface": json.dumps({"info": {"features": hf}}, separators=(",", ":")).encode()}
    return pa.schema(fields, metadata=meta)


def info_features(image_keys: Sequence[str], fps: float, spec: VideoSpec) -> dict:
    feats: dict[str, Any] = {}
    for key in image_keys:
        feats[key] = {
            "dtype": "video",
            "shape": list(IMAGE_SHAPE),
            "names": ["height", "width", "channels"],
            "info": spec.info(IMAGE_SHAPE[0], IMAGE_SHAPE[1], fps),
        }
    for k, d, n, names in _NUMERIC_FEATURES:
        feats[k] = {"dtype": d, "shape": [n], "names": names}
    for k, d in _INDEX_FEATURES:
        feats[k] = {"dtype": d, "shape": [1], "names": None}
    return feats


# ---------------------------------------------------------------------------------------------- helpers
def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _atomic_write_json(path: Path, obj: Any) -> None:
    _atomic_write_bytes(path, (json.dumps(obj, indent=4, allow_nan=False) + "\n").encode())


def _atomic_write_table(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    pq.write_table(table, tmp, compression="snappy")
    os.replace(tmp, path)


def _fixed_list(arr: np.ndarray, dtype: pa.DataType) -> pa.Array:
    arr = np.ascontiguousarray(arr)
    flat = pa.array(arr.reshape(-1), type=dtype)
    return pa.FixedSizeListArray.from_arrays(flat, arr.shape[1])


def chunk_file(slot: int, chunks_size: int = DEFAULT_CHUNKS_SIZE) -> tuple[int, int]:
    return slot // chunks_size, slot % chunks_size


def data_path(chunk: int, file: int) -> str:
    return f"data/chunk-{chunk:03d}/file-{file:03d}.parquet"


def video_path(key: str, chunk: int, file: int) -> str:
    return f"videos/{key}/chunk-{chunk:03d}/file-{file:03d}.mp4"


def _image_stats(frames: np.ndarray) -> RunningStats:
    """Per-channel stats of images scaled to [0, 1] on a subsample of frames and pixels (as LeRobot)."""
    T = frames.shape[0]
    step = max(1, T // 100)
    sub = frames[::step, ::4, ::4].reshape(-1, 3).astype(np.float64) / 255.0
    rs = RunningStats(3)
    rs.update(sub)
    rs.frames = int(T)
    return rs


def _episode_stats(ep: EpisodeData, image_keys: Sequence[str]) -> dict[str, RunningStats]:
    T = len(ep)
    out = {
        OBS_STATE: RunningStats(DIM, name=OBS_STATE).update(ep.state, ep.state_mask),
        ACTION: RunningStats(DIM, name=ACTION).update(ep.action, ep.action_mask),
        OBS_STATE_MASK: RunningStats(DIM, name=OBS_STATE_MASK).update(ep.state_mask.astype(np.float64)),
        ACTION_MASK: RunningStats(DIM, name=ACTION_MASK).update(ep.action_mask.astype(np.float64)),
        KEYPOINTS: RunningStats(KEYPOINT_DIM, name=KEYPOINTS).update(ep.keypoints_2d, ignore_nan=True),
        "timestamp": RunningStats(1).update(np.asarray(ep.timestamps, np.float32)[:, None]),
        "frame_index": RunningStats(1).update(np.arange(T, dtype=np.float64)[:, None]),
    }
    for key in image_keys:
        out[key] = _image_stats(np.asarray(ep.images[key]))
    return out


# ---------------------------------------------------------------------------------------------- parts
def part_dir(root: Path, slot: int) -> Path:
    return Path(root) / ".innon" / "parts" / f"slot-{slot:09d}"


def part_exists(root, slot: int) -> bool:
    return (part_dir(Path(root), slot) / "part.json").is_file()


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
    chunk, file = chunk_file(slot, chunks_size)
    final = part_dir(root, slot)
    tmp = final.with_name(final.name + f".tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        for key in image_keys:
            encode_video(tmp / _pending_video(key), ep.images[key], fps=fps, spec=spec)
        T = len(ep)
        cols = {
            OBS_STATE: _fixed_list(np.asarray(ep.state, np.float32), pa.float32()),
            OBS_STATE_MASK: _fixed_list(np.asarray(ep.state_mask, bool), pa.bool_()),
            ACTION: _fixed_list(np.asarray(ep.action, np.float32), pa.float32()),
            ACTION_MASK: _fixed_list(np.asarray(ep.action_mask, bool), pa.bool_()),
            KEYPOINTS: _fixed_list(np.asarray(ep.keypoints_2d, np.float32), pa.float32()),
            "timestamp": pa.array((np.arange(T) / fps).astype(np.float32)),
            "frame_index": pa.array(np.arange(T, dtype=np.int64)),
        }
        pq.write_table(pa.table(cols), tmp / "frames.parquet", compression="snappy")
        stats = _episode_stats(ep, image_keys)
        shapes = {k: (3, 1, 1) for k in image_keys}
        meta = {
            "format": PART_FORMAT,
            "slot": int(slot),
            "length": T,
            "task": ep.task,
            "embodiment": ep.embodiment,
            "source": ep.source,
            "original_file": ep.original_file,
            "image_keys": list(image_keys),
            "fps": fps,
            # Per-episode LeRobot entries are computed here, in the (parallel) worker; only state and
            # action keep their mergeable histograms, for exact per-embodiment quantiles.
            "lerobot_stats": {f: lerobot_entry(rs, shapes.get(f)) for f, rs in stats.items()},
            "stats": stats_state({"episode": {f: stats[f] for f in MERGED_FEATURES}}),
            "extra": dict(extra or {}),
        }
        (tmp / "part.json").write_text(json.dumps(meta, allow_nan=False))
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    settle_videos(root, slot, image_keys, chunks_size)
    return final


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


def _read_part(root: Path, slot_dir: Path) -> dict:
    try:
        meta = json.loads((slot_dir / "part.json").read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(str(slot_dir), "part.json", f"unreadable: {e}") from e
    if meta.get("format") != PART_FORMAT:
        raise DatasetError(str(slot_dir), "part.json", f"unknown format {meta.get('format')!r}")
    return meta


def list_parts(root) -> list[int]:
    d = Path(root) / ".innon" / "parts"
    if not d.is_dir():
        return []
    slots = []
    for p in d.iterdir():
        if p.name.startswith("slot-") and ".tmp" not in p.name and (p / "part.json").is_file():
            slots.append(int(p.name[5:]))
    return sorted(slots)


# ---------------------------------------------------------------------------------------------- finalise
def _exact_entry(x: np.ndarray) -> dict[str, list]:
    """LeRobot stats entry of a 1-d feature, exactly (the index columns: cheap, no histogram)."""
    qs = np.quantile(x, LEROBOT_QUANTILES)
    out = {
        "min": [float(x.min())],
        "max": [float(x.max())],
        "mean": [float(x.mean())],
        "std": [float(x.std())],
    }
    out["count"] = [int(x.size)]
    out.update({quantile_key(q): [float(v)] for q, v in zip(LEROBOT_QUANTILES, qs)})
    return out


def aggregate_entries(entries: list[dict]) -> dict[str, list]:
    """Merge per-episode LeRobot entries the way LeRobot does (count-weighted means, pooled variance,
    min/max, count-weighted quantiles). Used for features whose exact quantiles nobody normalises by
    (images, masks, keypoints, timestamps, indices); state and action are merged exactly instead."""
    n = np.array([e["count"][0] for e in entries], np.float64)
    w = (n / n.sum()).reshape((-1,) + (1,) * np.ndim(entries[0]["mean"]))
    mean = np.array([e["mean"] for e in entries], np.float64)
    var = np.array([e["std"] for e in entries], np.float64) ** 2
    m = (w * mean).sum(0)
    out = {
        "min": np.min([e["min"] for e in entries], 0).tolist(),
        "max": np.max([e["max"] for e in entries], 0).tolist(),
        "mean": m.tolist(),
        "std": np.sqrt(np.maximum((w * (var + (mean - m) ** 2)).sum(0), 0)).tolist(),
        "count": [int(n.sum())],
    }
    for q in LEROBOT_QUANTILES:
        k = quantile_key(q)
        out[k] = (w * np.array([e[k] for e in entries], np.float64)).sum(0).tolist()
    return out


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


def finalize(
    root,
    fps: float = 30.0,
    robot_type: str | None = None,
    spec: VideoSpec = DEFAULT_SPEC,
    chunks_size: int = DEFAULT_CHUNKS_SIZE,
    lock: bool = True,
) -> dict:
    """Assemble every complete part under `root` into the LeRobot v3 files. Returns info.json's dict.

    Deterministic: depends only on the parts present, not on the order they were written in.
    Runs under `OUT/.innon/finalize.lock` (raises locks.LockHeld while a live process assembles;
    `lock=False` when the caller holds it). Deletes only files an earlier assembly recorded in
    `.innon/assembled.json` (data, videos and episode-table files of slots that lost their part)
    and temporary files of killed assemblies: never a file it did not write.
    """
    root = Path(root)
    if lock:
        with finalize_lock(root):
            return finalize(root, fps, robot_type, spec, chunks_size, lock=False)
    remove_temporaries(assembly_temporaries(root))
    slots = list_parts(root)
    parts = [_read_part(root, part_dir(root, s)) for s in slots]
    image_keys: list[str] = parts[0]["image_keys"] if parts else [HEAD_IMAGE]
    for p in parts:
        if p["image_keys"] != image_keys:
            raise DatasetError(
                f"slot {p['slot']}", "image_keys", f"{p['image_keys']} differs from {image_keys}"
            )
        if abs(p["fps"] - fps) > 1e-9:
            raise DatasetError(f"slot {p['slot']}", "fps", f"{p['fps']} differs from the dataset's {fps}")
    for slot in slots:
        settle_videos(root, slot, image_keys, chunks_size)  # a writer killed before moving them
    # What this assembly writes; recorded (with the previous record) before writing, so that a
    # killed assembly still knows every file it may have to remove later. Recorded compactly as
    # slots (a path per file would be ~100 bytes per episode).
    group = {
        "chunks_size": int(chunks_size),
        "image_keys": list(image_keys),
        "slots": [int(s) for s in slots],
        "episode_tables": (len(slots) + chunks_size - 1) // chunks_size,
    }
    old_groups = _read_assembled(root)
    new_files, old_files = _assembled_paths([group]), _assembled_paths(old_groups)
    _write_assembled(root, [*old_groups, group])
    tasks: list[str] = []
    task_index: dict[str, int] = {}
    for p in parts:
        if p["task"] not in task_index:
            task_index[p["task"]] = len(tasks)
            tasks.append(p["task"])
    schema = data_schema()
    rows = []
    emb_stats: dict[str, dict[str, RunningStats]] = {}
    entries: dict[str, list[dict]] = {}
    offset = 0
    for ep_idx, (slot, p) in enumerate(zip(slots, parts)):
        T = int(p["length"])
        chunk, file = chunk_file(slot, chunks_size)
        rel = data_path(chunk, file)
        assigned = {"episode_index": ep_idx, "offset": offset, "task_index": task_index[p["task"]]}
        marker = part_dir(root, slot) / "assigned.json"
        # Incremental: a data file already written with the same indices is identical: keep it.
        if not ((root / rel).is_file() and marker.is_file() and json.loads(marker.read_text()) == assigned):
            frames = pq.read_table(part_dir(root, slot) / "frames.parquet")
            if frames.num_rows != T:
                raise DatasetError(f"slot {slot}", "frames.parquet", f"{frames.num_rows} rows, part says {T}")
            cols = {name: frames.column(name) for name in frames.column_names}
            cols["episode_index"] = pa.array(np.full(T, ep_idx, np.int64))
            cols["index"] = pa.array(np.arange(offset, offset + T, dtype=np.int64))
            cols["task_index"] = pa.array(np.full(T, task_index[p["task"]], np.int64))
            _atomic_write_table(root / rel, pa.table([cols[f.name] for f in schema], schema=schema))
            _atomic_write_bytes(marker, json.dumps(assigned).encode())
        ep_entries = dict(p["lerobot_stats"])
        ep_entries["episode_index"] = _exact_entry(np.full(T, ep_idx, np.float64))
        ep_entries["index"] = _exact_entry(np.arange(offset, offset + T, dtype=np.float64))
        ep_entries["task_index"] = _exact_entry(np.full(T, task_index[p["task"]], np.float64))
        for feat, entry in ep_entries.items():
            entries.setdefault(feat, []).append(entry)
        merged = load_stats_state(p["stats"], where=f"slot {slot}")["episode"]
        emb_stats = merge_groups(emb_stats, {p["embodiment"]: merged})
        row: dict[str, Any] = {
            "episode_index": ep_idx,
            "tasks": [p["task"]],
            "length": T,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": offset,
            "dataset_to_index": offset + T,
        }
        for key in image_keys:
            row[f"videos/{key}/chunk_index"] = chunk
            row[f"videos/{key}/file_index"] = file
            row[f"videos/{key}/from_timestamp"] = 0.0
            row[f"videos/{key}/to_timestamp"] = T / fps
        for feat, entry in ep_entries.items():
            for k, v in entry.items():
                row[f"stats/{feat}/{k}"] = v
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = chunk_file(
            ep_idx // chunks_size, chunks_size
        )
        for k in EXTRA_EPISODE_COLUMNS:
            row[k] = p["task"] if k == "instruction" else p[k]
        rows.append(row)
        offset += T
    # Files an earlier assembly wrote for slots that no longer have a part (stale output).
    for rel in sorted(old_files - new_files):
        (root / rel).unlink(missing_ok=True)
    # Episode table: one file per `chunks_size` episodes.
    for start in range(0, len(rows), chunks_size):
        block = rows[start : start + chunks_size]
        c, f = chunk_file(start // chunks_size, chunks_size)
        _atomic_write_table(
            root / f"meta/episodes/chunk-{c:03d}/file-{f:03d}.parquet", _episodes_table(block)
        )
    _atomic_write_table(root / "meta" / "tasks.parquet", _tasks_table(tasks))
    # stats.json: state and action exactly (histograms merged over embodiments, in name order);
    # the other features aggregated from the per-episode entries as LeRobot itself aggregates.
    stats_json = {feat: aggregate_entries(es) for feat, es in entries.items()}
    emb = dict(sorted(emb_stats.items()))
    if emb:
        merged_all = merge_groups(*({"all": feats} for feats in emb.values()))["all"]
        for feat, rs in merged_all.items():
            stats_json[feat] = lerobot_entry(rs)
    _atomic_write_json(root / "meta" / "stats.json", stats_json)
    _atomic_write_json(
        root / "meta" / "embodiment_stats.json",
        {
            "format": "innon.embodiment_stats/1",
            "embodiments": {
                e: {f: rs.summary((0.01, 0.10, 0.50, 0.90, 0.99)) for f, rs in feats.items()}
                for e, feats in emb.items()
            },
            "state": stats_state(emb),
        },
    )
    embodiments = sorted({p["embodiment"] for p in parts})
    info = {
        "codebase_version": CODEBASE_VERSION,
        "fps": int(fps) if float(fps).is_integer() else fps,
        "features": info_features(image_keys, fps, spec),
        "total_episodes": len(parts),
        "total_frames": offset,
        "total_tasks": len(tasks),
        "chunks_size": chunks_size,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "robot_type": robot_type or (embodiments[0] if len(embodiments) == 1 else "mixed"),
        "splits": {"train": f"0:{len(parts)}"},
    }
    _atomic_write_json(root / "meta" / "info.json", info)
    _write_assembled(root, [group])
    return info


ASSEMBLED_FILE = "assembled.json"


def finalize_lock(root) -> OwnerLock:
    """The lock one assembly of `root` holds (names its owner; broken when the owner is gone)."""
    return OwnerLock(Path(root) / ".innon" / "finalize.lock")


def _read_assembled(root: Path) -> list[dict]:
    path = root / ".innon" / ASSEMBLED_FILE
    if not path.is_file():
        return []  # assembled by innon before records existed, or never: nothing to remove
    try:
        groups = json.loads(path.read_text())["groups"]
        for g in groups:
            ok = all(isinstance(x, int) for x in [g["chunks_size"], g["episode_tables"], *g["slots"]])
            # A hand-edited record must not name paths outside the dataset's own folders.
            ok = (
                ok
                and g["chunks_size"] > 0
                and all(isinstance(k, str) and k and "/" not in k and ".." not in k for k in g["image_keys"])
            )
            if not ok:
                raise ValueError(f"bad entry {str(g)[:80]}")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise DatasetError(str(path), "groups", f"unreadable record of assembled files: {e}") from e
    return groups


def _assembled_paths(groups: list[dict]) -> set[str]:
    """Dataset-relative paths of the data, video and episode-table files the groups describe."""
    files: set[str] = set()
    for g in groups:
        cs = g["chunks_size"]
        for s in g["slots"]:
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


def _episodes_table(rows: list[dict]) -> pa.Table:
    cols = list(rows[0].keys())
    arrays = []
    fields = []
    for c in cols:
        vals = [r[c] for r in rows]
        if c == "tasks":
            t = pa.list_(pa.string())
        elif c.startswith("stats/"):
            depth = np.ndim(vals[0])
            base = pa.int64() if c.endswith("/count") else pa.float64()
            t = base
            for _ in range(depth):
                t = pa.list_(t)
        elif c in EXTRA_EPISODE_COLUMNS:
            t = pa.string()
        elif c.endswith("_timestamp"):
            t = pa.float64()
        else:
            t = pa.int64()
        fields.append(pa.field(c, t))
        arrays.append(pa.array(vals, type=t))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


# ---------------------------------------------------------------------------------------------- writer
class LeRobotWriter:
    """Write episodes into a LeRobot v3 dataset; metadata is (re)written on close.

    >>> with LeRobotWriter(root, fps=30, robot_type="human") as w:
    ...     k = w.add_episode(ep)

    Opening an existing dataset appends after its last slot. Converters with several workers call
    `write_part` per slot in the workers and `finalize` once (see innon.datasets.convert).
    """

    def __init__(
        self,
        root,
        fps: float = 30.0,
        image_keys: Sequence[str] = (HEAD_IMAGE,),
        robot_type: str | None = None,
        video_spec: VideoSpec = DEFAULT_SPEC,
        chunks_size: int = DEFAULT_CHUNKS_SIZE,
    ):
        self.root = Path(root)
        self.fps = float(fps)
        self.image_keys = tuple(image_keys)
        self.robot_type = robot_type
        self.spec = video_spec
        self.chunks_size = chunks_size
        ours = (self.root / ".innon" / "parts").is_dir() or (self.root / ".innon" / ASSEMBLED_FILE).is_file()
        if (self.root / "meta" / "info.json").is_file() and not ours:
            # Appending would rewrite its meta files and episode table from our (absent) parts.
            raise DatasetError(
                str(self.root),
                ".innon/parts",
                "holds a LeRobot dataset that innon's writer did not write: refusing to append to it",
            )
        self.root.mkdir(parents=True, exist_ok=True)
        # Part folders of a killed writer on this host (a live writer elsewhere keeps its own).
        remove_temporaries(
            p
            for p in part_temporaries(self.root)
            if owner_alive({"pid": tmp_pid(p.name), "host": _HOST}) is False
        )
        existing = list_parts(self.root)
        self._next_slot = existing[-1] + 1 if existing else 0
        self._num_episodes = len(existing)
        self.info: dict | None = None

    def add_episode(self, ep: EpisodeData, slot: int | None = None) -> int:
        """Write one episode; returns its episode_index (valid when slots are added in order)."""
        slot = self._next_slot if slot is None else int(slot)
        write_part(self.root, slot, ep, self.fps, self.image_keys, self.spec, self.chunks_size)
        self._next_slot = max(self._next_slot, slot + 1)
        self._num_episodes += 1
        return self._num_episodes - 1

    def close(self) -> dict:
        self.info = finalize(self.root, self.fps, self.robot_type, self.spec, self.chunks_size)
        return self.info

    def __enter__(self) -> LeRobotWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # Finalise also after an error: every part already written is complete and stays usable.
        self.close()


# ---------------------------------------------------------------------------------------------- reader
def _read_json(path: Path) -> dict:
    """A JSON object from a dataset's meta file; any problem is a DatasetError naming the file."""
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(str(path), "json", f"not valid JSON ({e.msg} at line {e.lineno})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(str(path), "file", f"cannot be read ({e})") from None
    if not isinstance(d, dict):
        raise DatasetError(str(path), "json", f"expected an object, got {type(d).__name__}")
    return d


def _read_parquet(path: Path) -> pa.Table:
    """A parquet table; a missing, truncated or corrupt file is a DatasetError naming it."""
    try:
        return pq.read_table(path)
    except FileNotFoundError:
        raise DatasetError(str(path), "file", "missing") from None
    except (pa.ArrowException, OSError) as e:
        raise DatasetError(str(path), "parquet", f"unreadable, truncated or corrupt ({e})") from None


class LeRobotDataset:
    """Read a unified (LeRobot v3) dataset: info, episode table, frames as numpy, video frames."""

    def __init__(self, root):
        self.root = Path(root)
        info_path = self.root / "meta" / "info.json"
        if not info_path.is_file():
            raise DatasetError(str(self.root), "meta/info.json", "missing: not a LeRobot v3 dataset")
        self.info = _read_json(info_path)
        if self.info.get("codebase_version") != CODEBASE_VERSION:
            raise DatasetError(
                str(info_path),
                "codebase_version",
                f"{self.info.get('codebase_version')!r}, expected {CODEBASE_VERSION}",
            )
        # the fields the reader relies on, checked here so that a hand-edited or truncated
        # info.json is one error naming the file and the field, not a KeyError later
        for key, types in (
            ("fps", (int, float)),
            ("total_episodes", int),
            ("total_frames", int),
            ("features", dict),
        ):
            if key not in self.info:
                raise DatasetError(str(info_path), key, "missing")
            if isinstance(self.info[key], bool) or not isinstance(self.info[key], types):
                raise DatasetError(str(info_path), key, f"{self.info[key]!r} has the wrong type")
        self.fps = float(self.info["fps"])
        if not self.fps > 0:
            raise DatasetError(str(info_path), "fps", f"{self.fps} must be > 0")
        self.features = self.info["features"]
        self.image_keys = [
            k for k, v in self.features.items() if isinstance(v, dict) and v.get("dtype") == "video"
        ]
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if files:
            tables = [_read_parquet(f) for f in files]
            try:
                self._episodes = pa.concat_tables(tables, promote_options="default")
            except pa.ArrowInvalid as e:
                raise DatasetError(
                    str(self.root / "meta" / "episodes"), "schema", f"files disagree: {e}"
                ) from None
        else:
            self._episodes = None
        tasks_path = self.root / "meta" / "tasks.parquet"
        t = _read_parquet(tasks_path)
        for col in ("task_index", "task"):
            if col not in t.column_names:
                raise DatasetError(str(tasks_path), col, "column missing")
        self.tasks: list[str] = [None] * t.num_rows  # type: ignore[list-item]
        for i, s in zip(t.column("task_index").to_pylist(), t.column("task").to_pylist()):
            if not 0 <= i < t.num_rows:
                raise DatasetError(str(tasks_path), "task_index", f"{i} outside 0..{t.num_rows - 1}")
            self.tasks[i] = s
        stats_path = self.root / "meta" / "stats.json"
        self.stats = _read_json(stats_path) if stats_path.is_file() else None
        emb_path = self.root / "meta" / "embodiment_stats.json"
        self.embodiment_stats = _read_json(emb_path) if emb_path.is_file() else None
        n = self.num_episodes
        if n != self.info["total_episodes"]:
            raise DatasetError(
                str(self.root), "meta/episodes", f"{n} episodes, info.json says {self.info['total_episodes']}"
            )
        self._frames_cache: dict[int, pa.Table] = {}

    @property
    def num_episodes(self) -> int:
        return 0 if self._episodes is None else self._episodes.num_rows

    @property
    def num_frames(self) -> int:
        return int(self.info["total_frames"])

    def episodes(self, columns: Sequence[str] | None = None) -> list[dict]:
        """The episode table as a list of dicts (stats columns left out unless asked for)."""
        if self._episodes is None:
            return []
        cols = columns or [c for c in self._episodes.column_names if not c.startswith("stats/")]
        return self._episodes.select(list(cols)).to_pylist()

    def episode(self, k: int) -> dict:
        if not 0 <= k < self.num_episodes:
            raise DatasetError(
                str(self.root), "episode_index", f"{k} out of range 0..{self.num_episodes - 1}"
            )
        return self.episodes()[k] if self.num_episodes < 64 else self._episodes.slice(k, 1).to_pylist()[0]

    def _episode_table(self, k: int) -> pa.Table:
        if k not in self._frames_cache:
            ep = self.episode(k)
            path = self.root / data_path(ep["data/chunk_index"], ep["data/file_index"])
            t = _read_parquet(path)
            ep_col = np.asarray(t.column("episode_index"))
            if not (ep_col == k).all():
                t = t.filter(pa.compute.equal(t.column("episode_index"), k))
            if t.num_rows != ep["length"]:
                raise DatasetError(
                    str(path), "length", f"{t.num_rows} rows for episode {k}, table says {ep['length']}"
                )
            self._frames_cache = {k: t}
        return self._frames_cache[k]

    def frames(self, k: int) -> dict[str, np.ndarray]:
        """Per-frame columns of episode k as numpy arrays ((T, D) for vectors)."""
        t = self._episode_table(k)
        out = {}
        for name in t.column_names:
            col = t.column(name).combine_chunks()
            if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
                n = col.type.list_size if pa.types.is_fixed_size_list(col.type) else None
                vals = col.flatten().to_numpy(zero_copy_only=False)
                out[name] = np.array(vals.reshape(len(col), n if n else -1))
            else:
                out[name] = np.array(col.to_numpy(zero_copy_only=False))
        return out

    def video_path(self, k: int, key: str = HEAD_IMAGE) -> Path:
        ep = self.episode(k)
        return self.root / video_path(key, ep[f"videos/{key}/chunk_index"], ep[f"videos/{key}/file_index"])

    def video_frames(self, k: int, indices=None, key: str = HEAD_IMAGE) -> np.ndarray:
        """Decoded frames (n, 240, 320, 3) uint8 of episode k (all frames when indices is None)."""
        ep = self.episode(k)
        start = float(ep[f"videos/{key}/from_timestamp"])
        with VideoReader(self.video_path(k, key)) as r:
            first = int(round(start * self.fps))
            idx = np.arange(ep["length"]) if indices is None else np.asarray(indices, np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= ep["length"]):
                raise DatasetError(
                    str(self.video_path(k, key)), key, f"frame index out of range for episode {k}"
                )
            return r.read(idx + first)
