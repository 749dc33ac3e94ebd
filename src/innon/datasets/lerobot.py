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
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from innon.atomic import atomic_target
from innon.atomic import write_bytes as _atomic_write_bytes
from innon.errors import UserError
from innon.space import DIM, FINGERS, SIDES, SLOTS
from innon.space.keys import ACTION, ACTION_MASK, HEAD_IMAGE, KEYPOINTS, OBS_STATE, OBS_STATE_MASK

from .locks import owner_alive, remove_temporaries, tmp_pid
from .video import DEFAULT_SPEC, VideoReader, VideoSpec

CODEBASE_VERSION = "v3.0"
_HOST = socket.gethostname()
IMAGE_SHAPE = (240, 320, 3)
KEYPOINT_POINTS = ("wrist",) + tuple(f"{f}_tip" for f in FINGERS)
KEYPOINT_DIM = 2 * len(KEYPOINT_POINTS) * 2  # sides x points x (u, v) = 24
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
def _atomic_write_json(path: Path, obj: Any) -> None:
    _atomic_write_bytes(path, (json.dumps(obj, indent=4, allow_nan=False) + "\n").encode())


def _atomic_write_table(path: Path, table: pa.Table) -> None:
    with atomic_target(path) as tmp:
        pq.write_table(table, tmp, compression="snappy")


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
        ours = (self.root / ".innon" / "parts").is_dir() or (
            self.root / ".innon" / "assembled.json"
        ).is_file()
        if (self.root / "meta" / "info.json").is_file() and not ours:
            # Appending would rewrite its meta files and episode table from our (absent) parts.
            raise DatasetError(
                str(self.root),
                ".innon/parts",
                "holds a LeRobot dataset that innon's writer did not write: refusing to append to it",
            )
        self.root.mkdir(parents=True, exist_ok=True)
        from .assembly import list_parts, part_temporaries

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
        from .assembly import write_part

        slot = self._next_slot if slot is None else int(slot)
        write_part(self.root, slot, ep, self.fps, self.image_keys, self.spec, self.chunks_size)
        self._next_slot = max(self._next_slot, slot + 1)
        self._num_episodes += 1
        return self._num_episodes - 1

    def close(self) -> dict:
        from .assembly import finalize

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


def _read_parquet(path: Path, columns: Sequence[str] | None = None) -> pa.Table:
    """A parquet table; a missing, truncated or corrupt file is a DatasetError naming it."""
    try:
        return pq.read_table(path, columns=list(columns) if columns is not None else None)
    except FileNotFoundError:
        raise DatasetError(str(path), "file", "missing") from None
    except (pa.ArrowException, OSError) as e:
        raise DatasetError(str(path), "parquet", f"unreadable, truncated or corrupt ({e})") from None


def _episode_rows(episode_index: np.ndarray) -> dict[int, tuple[int, int] | np.ndarray]:
    """Episode -> its rows in a data file: (start, length) when they are one run (files written an
    episode at a time, in any episode order), else their row numbers in file order."""
    ep = np.asarray(episode_index, np.int64)
    if not ep.size:
        return {}
    order = np.argsort(ep, kind="stable")  # rows of one episode stay in file order
    sorted_ep = ep[order]
    starts = np.r_[0, np.flatnonzero(np.diff(sorted_ep)) + 1]
    stops = np.r_[starts[1:], ep.size]
    run = order[stops - 1] - order[starts] == stops - starts - 1  # ascending rows: a run iff no gap
    return {
        int(sorted_ep[a]): (int(order[a]), int(b - a)) if one else order[a:b]
        for a, b, one in zip(starts, stops, run)
    }


def _rows_of(t: pa.Table, rows: dict, k: int) -> pa.Table:
    sel = rows.get(k)
    if sel is None:
        return t.slice(0, 0)
    if isinstance(sel, tuple):
        return t.slice(*sel)  # one run of rows (LeRobot's and innon's files): no copy
    return t.take(sel)


def _to_numpy(t: pa.Table, columns: Sequence[str] | None) -> dict[str, np.ndarray]:
    out = {}
    for name in t.column_names:
        if columns is not None and name not in columns:
            continue
        col = t.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type):
            n = col.type.list_size if pa.types.is_fixed_size_list(col.type) else None
            vals = col.flatten().to_numpy(zero_copy_only=False)
            out[name] = np.array(vals.reshape(len(col), n if n else -1))
        else:
            out[name] = np.array(col.to_numpy(zero_copy_only=False))
    return out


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
        self._episode_files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        # The per-episode statistics columns (most of the table: ~10 KB per episode) are read only
        # when asked for: a 300k-episode dataset opens without them in a fraction of a second.
        self._episodes = self._read_episodes(stats=False)
        self._episodes_full: pa.Table | None = None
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
        self._frames_cache: dict[tuple, pa.Table] = {}
        # the last data file read: (path, columns), its table, and where each episode's rows are
        self._file_cache: tuple[tuple, pa.Table, dict] | None = None

    def _read_episodes(self, stats: bool) -> pa.Table | None:
        if not self._episode_files:
            return None
        tables = []
        for f in self._episode_files:
            try:
                names = pq.read_schema(f).names
            except (pa.ArrowException, OSError) as e:
                raise DatasetError(str(f), "parquet", f"unreadable, truncated or corrupt ({e})") from None
            cols = names if stats else [c for c in names if not c.startswith("stats/")]
            tables.append(_read_parquet(f, cols))
        try:
            return pa.concat_tables(tables, promote_options="default")
        except pa.ArrowInvalid as e:
            raise DatasetError(
                str(self.root / "meta" / "episodes"), "schema", f"files disagree: {e}"
            ) from None

    @property
    def num_episodes(self) -> int:
        return 0 if self._episodes is None else self._episodes.num_rows

    def _table_with(self, columns: Sequence[str]) -> pa.Table:
        if any(c.startswith("stats/") for c in columns):
            if self._episodes_full is None:
                self._episodes_full = self._read_episodes(stats=True)
            return self._episodes_full
        return self._episodes

    def episode_columns(self, columns: Sequence[str]) -> dict[str, np.ndarray]:
        """Columns of the episode table as arrays (numbers as numpy, strings and LeRobot's one-task
        lists as object arrays of str): what a loader over 300k episodes needs, without a dict per
        episode. A column the table lacks is a DatasetError naming it."""
        if self._episodes is None:
            return {c: np.array([]) for c in columns}
        table = self._table_with(columns)
        out = {}
        for c in columns:
            if c not in table.column_names:
                raise DatasetError(str(self.root / "meta" / "episodes"), c, "column missing")
            col = table.column(c)
            if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
                # a null reads as "" (as the episode dicts' `or` fallbacks treat it), not "None"
                out[c] = np.array(col.fill_null("").to_pylist(), dtype=object)
            elif pa.types.is_list(col.type):
                out[c] = np.array([v[0] if v else "" for v in col.to_pylist()], dtype=object)
            else:
                out[c] = col.to_numpy(zero_copy_only=False)
        return out

    @property
    def num_frames(self) -> int:
        return int(self.info["total_frames"])

    def episodes(self, columns: Sequence[str] | None = None) -> list[dict]:
        """The episode table as a list of dicts (stats columns left out unless asked for)."""
        if self._episodes is None:
            return []
        cols = list(columns or [c for c in self._episodes.column_names if not c.startswith("stats/")])
        return self._table_with(cols).select(cols).to_pylist()

    def episode(self, k: int) -> dict:
        if not 0 <= k < self.num_episodes:
            raise DatasetError(
                str(self.root), "episode_index", f"{k} out of range 0..{self.num_episodes - 1}"
            )
        return self.episodes()[k] if self.num_episodes < 64 else self._episodes.slice(k, 1).to_pylist()[0]

    def _data_file(self, path: Path, columns: Sequence[str] | None) -> tuple[pa.Table, dict]:
        """A data file's table (``columns`` and episode_index) and where each episode's rows are.

        LeRobot's own datasets hold many episodes per file: each file is read once (the last one
        is kept), and the episodes' rows come from one pass over its episode_index column
        (filtering the file per episode would be quadratic in the episodes per file)."""
        key = (path, None if columns is None else tuple(columns))
        if self._file_cache is not None and self._file_cache[0] == key:
            return self._file_cache[1], self._file_cache[2]
        cols = None if columns is None else list(dict.fromkeys([*columns, "episode_index"]))
        try:
            t = _read_parquet(path, cols)
        except DatasetError:  # a column is missing (or the file is bad): find out which
            t = _read_parquet(path)
            if cols is not None:
                t = t.select([c for c in cols if c in t.column_names])
        if "episode_index" not in t.column_names:
            raise DatasetError(str(path), "episode_index", "column missing")
        rows = _episode_rows(np.asarray(t.column("episode_index")))
        self._file_cache = (key, t, rows)
        return t, rows

    def _episode_table(self, k: int, columns: Sequence[str] | None = None) -> pa.Table:
        key = (k, tuple(columns) if columns is not None else None)
        if key not in self._frames_cache:
            ep = self.episode(k)
            path = self.root / data_path(ep["data/chunk_index"], ep["data/file_index"])
            t, rows = self._data_file(path, columns)
            t = _rows_of(t, rows, k)
            if t.num_rows != ep["length"]:
                raise DatasetError(
                    str(path), "length", f"{t.num_rows} rows for episode {k}, table says {ep['length']}"
                )
            self._frames_cache = {key: t}
        return self._frames_cache[key]

    def frames(self, k: int, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Per-frame columns of episode k as numpy arrays ((T, D) for vectors); `columns` picks
        some (absent ones are left out; the caller names what it misses)."""
        return _to_numpy(self._episode_table(k, columns), columns)

    def file_frames(
        self, chunk: int, file: int, columns: Sequence[str] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[int, tuple[int, int] | np.ndarray]]:
        """Every row of one data file as numpy arrays (as :meth:`frames`, episode_index included),
        and where each episode's rows are in them: ``(start, length)`` when one run, else row
        numbers. For readers that visit every episode (the frame cache): one conversion per file
        instead of one per episode."""
        t, rows = self._data_file(self.root / data_path(chunk, file), columns)
        return _to_numpy(t, None if columns is None else [*columns, "episode_index"]), rows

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


# The part writer and the assembler live in assembly.py, which imports this module: its names are
# re-exported lazily (PEP 562), so that either module may be imported first.
_ASSEMBLY_NAMES = frozenset(
    {
        "assembly_temporaries",
        "finalize",
        "finalize_lock",
        "list_parts",
        "part_dir",
        "part_exists",
        "part_temporaries",
        "settle_videos",
        "write_part",
    }
)


def __getattr__(name: str) -> Any:
    if name in _ASSEMBLY_NAMES:
        from . import assembly

        return getattr(assembly, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
