"""A dataset's per-frame state and action in one cache file, read with pread (see docs/PIPELINE.md).

The loader needs, per sample, one state row and the next H action rows with their masks. Holding
them in memory costs ~1 KB per frame per worker (a 1,000-hour mixture: 108 M frames, ~60 GB per
worker). Instead, the first open of a dataset writes them once into a NumPy ``.npy`` file of
fixed-size records (``RECORD``: state, action float32 and their masks, 590 bytes per frame, in
the dataset's global frame order), and every sample is one ``os.preadv`` of its rows into a fresh
array. Opening is then O(1) in the frames, and a worker's RSS holds only what it is decoding:
pages read with pread stay in the kernel's page cache, shared by every worker and process, and
never count towards a worker's RSS (an ``mmap`` would, up to the whole file over a long run).

The file lives in ``<dataset>/.innon/cache/`` for innon's own datasets (else, or when that is not
writable, in ``$XDG_CACHE_HOME/innon/frames/``), named by a fingerprint of the dataset's
``info.json``, episode tables and resolved path: a reassembly or a copy gets a new file; the
superseded ones are removed when it is built. Building reads every data file once (checking each
episode's rows and columns, with errors naming file and episode), under an owner lock so that
concurrent ranks build it once; it is written under a temporary name and renamed complete.
Editing data files by hand without reassembling needs ``rm -r <dataset>/.innon/cache``.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import numpy as np

from innon.atomic import atomic_target
from innon.space import DIM

from .assembly import progress_bar
from .lerobot import ACTION, ACTION_MASK, OBS_STATE, OBS_STATE_MASK, DatasetError, LeRobotDataset, data_path
from .locks import LockHeld, OwnerLock, describe_owner, remove_temporaries

RECORD = np.dtype(
    [
        ("state", "<f4", (DIM,)),
        ("action", "<f4", (DIM,)),
        ("state_mask", "?", (DIM,)),
        ("action_mask", "?", (DIM,)),
    ]
)
CACHE_VERSION = 1
# feature name -> field of the record array `read` returns
FIELD_OF = {OBS_STATE: "state", ACTION: "action", OBS_STATE_MASK: "state_mask", ACTION_MASK: "action_mask"}


class FrameStore:
    """Fixed-size frame records of one dataset in a ``.npy`` file: ``read(start, stop)`` returns
    rows [start, stop) as a fresh, writable RECORD array. Picklable (spawned workers reopen the
    file); after a fork the inherited descriptor is shared safely (pread has no file position)."""

    def __init__(self, path: str | Path, rows: int, offset: int):
        self.path, self.rows, self.offset = str(path), int(rows), int(offset)
        self._fd: int | None = None

    @classmethod
    def open(cls, path: str | Path) -> FrameStore:
        with open(path, "rb") as f:
            version = np.lib.format.read_magic(f)
            read = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read(f)
            offset = f.tell()
        if dtype != RECORD or fortran or len(shape) != 1:
            raise DatasetError(str(path), "frame cache", f"unexpected layout {dtype} {shape}: delete it")
        size = os.path.getsize(path)
        if size != offset + shape[0] * RECORD.itemsize:
            raise DatasetError(str(path), "frame cache", f"{size} bytes, expected more: delete it")
        return cls(path, shape[0], offset)

    def _descriptor(self) -> int:
        if self._fd is None:
            self._fd = os.open(self.path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        return self._fd

    def read(self, start: int, stop: int) -> np.ndarray:
        if not 0 <= start <= stop <= self.rows:
            raise IndexError(f"{self.path}: rows {start}:{stop} outside 0:{self.rows}")
        out = np.empty(stop - start, RECORD)
        view = memoryview(out).cast("B")
        pos, done = self.offset + start * RECORD.itemsize, 0
        while done < len(view):  # a short read is legal (signals, network file systems): continue
            n = os.preadv(self._descriptor(), [view[done:]], pos + done)
            if n <= 0:
                raise DatasetError(
                    self.path, "frame cache", f"truncated at row {start + done // RECORD.itemsize}"
                )
            done += n
        return out

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __getstate__(self) -> dict:
        return {"path": self.path, "rows": self.rows, "offset": self.offset}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["path"], state["rows"], state["offset"])

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass


def fingerprint(ds: LeRobotDataset) -> str:
    """What the cache depends on: info.json, the episode tables (size, mtime), the resolved root."""
    h = hashlib.sha1(f"innon.frames/{CACHE_VERSION}\0{ds.root.resolve()}\0".encode())
    h.update((ds.root / "meta" / "info.json").read_bytes())
    for f in sorted((ds.root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        st = f.stat()
        h.update(f"{f.relative_to(ds.root)}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
    return h.hexdigest()[:20]


def cache_dir(root: Path, override: str | Path | None = None) -> Path:
    """Where the frame cache of the dataset at `root` lives (see the module docstring)."""
    if override:
        return Path(override).expanduser() / hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:16]
    own = root / ".innon"
    if own.is_dir() and os.access(own, os.W_OK):
        return own / "cache"
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "innon" / "frames" / hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:16]


def cache_path(ds: LeRobotDataset, override: str | Path | None = None) -> Path:
    """The file of the dataset's frame cache (present or not)."""
    return cache_dir(ds.root, override) / f"frames-{fingerprint(ds)}.npy"


def write_header(f, rows: int) -> int:
    """Write the ``.npy`` header of a ``rows``-record cache to ``f``; returns the data offset."""
    header = {"descr": np.lib.format.dtype_to_descr(RECORD), "fortran_order": False, "shape": (rows,)}
    np.lib.format.write_array_header_2_0(f, header)
    return f.tell()


def frame_store(ds: LeRobotDataset, override: str | Path | None = None, progress: bool = False) -> FrameStore:
    """The dataset's frame cache, built first if absent (waits while another process builds it)."""
    path = cache_path(ds, override)
    folder = path.parent
    said = False
    while True:
        if path.is_file():
            return FrameStore.open(path)
        folder.mkdir(parents=True, exist_ok=True)
        try:
            lock = OwnerLock(path.with_suffix(".lock")).acquire()
        except LockHeld as e:
            if not said:
                print(f"waiting for {describe_owner(e.owner, e.idle_s)} to build {path}", flush=True)
                said = True
            time.sleep(1.0)
            continue
        try:
            if not path.is_file():
                # a killed build's temporary (as large as the cache): only this lock's holder writes it
                remove_temporaries(folder.glob(f".{path.name}.tmp-*"))
                _build(ds, path, progress)
                for old in folder.glob("frames-*.npy"):
                    if old != path:  # superseded (reassembled or copied dataset); readers keep their fd
                        old.unlink(missing_ok=True)
        finally:
            lock.release()


def _build(ds: LeRobotDataset, path: Path, progress: bool) -> None:
    cols = ds.episode_columns(
        [
            "episode_index",
            "length",
            "dataset_from_index",
            "dataset_to_index",
            "data/chunk_index",
            "data/file_index",
        ]
    )
    total = int(ds.num_frames)
    order = np.argsort(cols["dataset_from_index"], kind="stable")
    # one read and one conversion per data file (LeRobot's hold many episodes), in row order
    files = list(zip(cols["data/chunk_index"][order].tolist(), cols["data/file_index"][order].tolist()))
    by_file: dict[tuple[int, int], list[int]] = {}
    for i, f in zip(order.tolist(), files):
        by_file.setdefault(f, []).append(i)
    bar = progress_bar(len(order), f"frame cache {ds.root.name}", progress)
    try:
        with atomic_target(path) as tmp, open(tmp, "wb") as f:
            offset = write_header(f, total)
            for (chunk, file), members in by_file.items():
                fr = rows = None
                for i in members:
                    k, T = int(cols["episode_index"][i]), int(cols["length"][i])
                    lo, hi = int(cols["dataset_from_index"][i]), int(cols["dataset_to_index"][i])
                    where = f"{ds.root}: episode {k}"
                    if hi - lo != T or lo < 0 or hi > total:
                        raise DatasetError(
                            where, "dataset_from_index", f"rows {lo}:{hi} for {T} frames of {total}"
                        )
                    if fr is None:
                        try:
                            fr, rows = ds.file_frames(chunk, file, columns=list(FIELD_OF))
                        except DatasetError as err:
                            raise DatasetError(where, err.field, str(err)) from err
                    sel = rows.get(k)
                    n = 0 if sel is None else sel[1] if isinstance(sel, tuple) else len(sel)
                    if n != T:
                        file_path = ds.root / data_path(chunk, file)
                        raise DatasetError(where, "length", f"{file_path}: {n} rows, episode length {T}")
                    if T == 0:  # nothing to write (innon's writer refuses them; other writers may not)
                        bar.update(1)
                        continue
                    if not isinstance(sel, tuple):
                        # rows in file order would be the episode's frames out of order
                        raise DatasetError(
                            where,
                            "episode_index",
                            f"{ds.root / data_path(chunk, file)}: the episode's rows are not consecutive "
                            "(LeRobot v3 keeps each episode's rows in one run)",
                        )
                    take = slice(sel[0], sel[0] + T)
                    rec = np.empty(T, RECORD)
                    for name, field in FIELD_OF.items():
                        if name not in fr:
                            raise DatasetError(where, name, "data file lacks this column")
                        rec[field] = fr[name][take]
                    f.seek(offset + lo * RECORD.itemsize)
                    f.write(rec.tobytes())
                    bar.update(1)
            f.truncate(offset + total * RECORD.itemsize)
    finally:
        bar.close()
