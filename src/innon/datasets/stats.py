"""Streaming, exactly mergeable per-feature statistics for (N, D) arrays with validity masks.

`RunningStats(dim)` accumulates count, mean, std (Chan's parallel update, float64), min, max and
a per-dimension histogram on a FIXED, data-independent grid: a signed logarithmic grid (bins
``[m0·g^k, m0·g^(k+1))`` for both signs, ``g = 1 + relative_bin_width``, one zero bin for
``|x| < m0``). Because every `RunningStats` with the same grid parameters bins values
identically, merging is adding counts: the histogram of merged stats IS the histogram of the
concatenated data, and quantiles read from it are within one bin width (0.5 % of the value
by default) of the exact quantiles of the concatenated data. Quantiles are never averaged.

Masked slots (mask False) are excluded per dimension; counts are per dimension.

`sparse_stats(x, mask)` gives the same statistics of one chunk (an episode) with the histogram
kept sparse (the occupied bins only): what a conversion worker stores per episode and the
assembler adds into the dense per-embodiment histogram, so that assembling 300k episodes never
holds more than one dense histogram per embodiment and feature. Serialised histograms are
compact (`to_dict`: sorted occupied bins delta-coded, zlib, base64; the former JSON lists are
still read). `exact_summary` gives exact per-episode LeRobot entries (numpy's quantiles).
See docs/PIPELINE.md and docs/DATASETS.md ("Assembly at scale").
"""

from __future__ import annotations

import base64
import math
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

STATS_FORMAT = "innon.running_stats/1"
HIST_ENCODING = "zlib-delta/1"  # see encode_hist
# Quantiles LeRobot (v3, 0.6) writes into meta/stats.json.
LEROBOT_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
# The keys of one LeRobot stats entry, in the order LeRobot writes them.
ENTRY_KEYS = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")


class StatsError(ValueError):
    """Bad input to statistics (shape, mask, non-finite values, incompatible grids)."""


@dataclass(frozen=True)
class Grid:
    """The shared histogram grid. Two stats merge only if their grids are equal."""

    relative_bin_width: float = 0.005
    min_magnitude: float = 1e-6  # |x| below this falls in the zero bin (width 2·min_magnitude)
    max_magnitude: float = 1e6  # |x| above this is clipped into the outermost bin (min/max stay exact)

    @property
    def k(self) -> int:
        """Number of magnitude bins per sign."""
        return math.ceil(
            math.log(self.max_magnitude / self.min_magnitude) / math.log1p(self.relative_bin_width)
        )

    @property
    def n_bins(self) -> int:
        return 2 * self.k + 1

    def bin_index(self, x: np.ndarray) -> np.ndarray:
        """Bin of every value (float64 in, int64 out); the zero bin is index ``k``."""
        k = self.k
        a = np.abs(x)
        with np.errstate(divide="ignore", invalid="ignore"):
            mag = np.floor(
                np.log(np.maximum(a, self.min_magnitude) / self.min_magnitude)
                / math.log1p(self.relative_bin_width)
            )
        mag = np.clip(mag, 0, k - 1).astype(np.int64)
        idx = np.where(x >= 0, k + 1 + mag, k - 1 - mag)
        return np.where(a < self.min_magnitude, k, idx)

    def bin_edges(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper value of bins ``idx``."""
        k = self.k
        g = 1.0 + self.relative_bin_width
        idx = np.asarray(idx, dtype=np.int64)
        pos = idx - (k + 1)
        neg = (k - 1) - idx
        lo_pos = self.min_magnitude * g ** pos.astype(np.float64)
        hi_pos = lo_pos * g
        hi_neg = -self.min_magnitude * g ** neg.astype(np.float64)
        lo_neg = hi_neg * g
        lo = np.where(idx > k, lo_pos, np.where(idx < k, lo_neg, -self.min_magnitude))
        hi = np.where(idx > k, hi_pos, np.where(idx < k, hi_neg, self.min_magnitude))
        return lo, hi

    def to_dict(self) -> dict[str, float]:
        return {
            "relative_bin_width": self.relative_bin_width,
            "min_magnitude": self.min_magnitude,
            "max_magnitude": self.max_magnitude,
        }


DEFAULT_GRID = Grid()


class RunningStats:
    """Per-dimension statistics of a stream of (N, D) arrays, mergeable exactly.

    >>> s = RunningStats(3); s.update(x, mask); s.merge(other); s.summary()["q01"]
    """

    def __init__(self, dim: int, grid: Grid = DEFAULT_GRID, name: str = ""):
        if dim <= 0:
            raise StatsError(f"{name or 'stats'}: dim must be positive, got {dim}")
        self.dim = int(dim)
        self.grid = grid
        self.name = name
        self.frames = 0  # rows seen (masked or not): LeRobot's scalar "count"
        self.count = np.zeros(dim, np.int64)
        self.mean = np.zeros(dim, np.float64)
        self.m2 = np.zeros(dim, np.float64)
        self.min = np.full(dim, np.inf)
        self.max = np.full(dim, -np.inf)
        self.hist = np.zeros((dim, grid.n_bins), np.int64)

    # ------------------------------------------------------------------ accumulation
    def update(self, x: Any, mask: Any = None, *, ignore_nan: bool = False, where: str = "") -> RunningStats:
        """Add rows ``x`` (N, D) (or (D,)); ``mask`` (N, D) or (D,) bool, True = valid.

        Non-finite values in valid slots are an error unless ``ignore_nan`` (then they count as
        masked: e.g. 2D keypoints that are NaN where not visible). ``where`` names the source in errors.
        """
        x, valid = _prepare(x, mask, self.dim, ignore_nan, where or self.name or "stats")
        self.frames += x.shape[0]
        n_b, mean_b, m2_b, mn, mx = _moments(x, valid)
        if not n_b.any():
            return self
        self._merge_moments(n_b, mean_b, m2_b)
        self.min = np.minimum(self.min, mn)
        self.max = np.maximum(self.max, mx)
        flat = _flat_bins(x, valid, self.grid)
        self.hist += np.bincount(flat, minlength=self.dim * self.grid.n_bins).reshape(self.hist.shape)
        return self

    def add(self, part: SparseStats) -> RunningStats:
        """Merge a :class:`SparseStats` into ``self`` (in place): the same as ``merge`` of its dense
        form, without building it. Returns self."""
        if part.dim != self.dim:
            raise StatsError(f"cannot merge stats of dim {part.dim} into dim {self.dim} ({self.name})")
        if part.grid != self.grid:
            raise StatsError(f"cannot merge stats on different histogram grids ({part.grid} vs {self.grid})")
        self.frames += part.frames
        if not part.count.any():
            return self
        self._merge_moments(part.count, part.mean, part.m2)
        self.min = np.minimum(self.min, part.min)
        self.max = np.maximum(self.max, part.max)
        # Occupied bins are unique within one SparseStats: a fancy-index add is exact.
        self.hist.reshape(-1)[part.bins] += part.counts
        return self

    def add_all(self, parts: Sequence[SparseStats]) -> RunningStats:
        """Merge many :class:`SparseStats` at once (in place; returns self): the histogram counts
        added with one bincount, the moments combined exactly as groups (total mean, then M2 =
        sum of M2 + sum of n (mean - total mean)^2) and merged into self with one Chan step."""
        if not parts:
            return self
        for p in parts:
            if p.dim != self.dim or p.grid != self.grid:
                raise StatsError(
                    f"cannot merge stats of dim {p.dim} / grid {p.grid} into {self.dim} / {self.grid}"
                )
        self.frames += sum(p.frames for p in parts)
        n = np.stack([p.count for p in parts])
        if not n.any():
            return self
        mean = np.stack([p.mean for p in parts])
        n_b = n.sum(0)
        safe = np.maximum(n_b, 1)
        mean_b = np.where(n_b > 0, (n * mean).sum(0) / safe, 0.0)
        m2_b = np.stack([p.m2 for p in parts]).sum(0) + (n * np.where(n > 0, mean - mean_b, 0.0) ** 2).sum(0)
        self._merge_moments(n_b, mean_b, m2_b)
        self.min = np.minimum(self.min, np.stack([p.min for p in parts]).min(0))
        self.max = np.maximum(self.max, np.stack([p.max for p in parts]).max(0))
        bins = np.concatenate([p.bins for p in parts])
        counts = np.concatenate([p.counts for p in parts])
        self.hist += (
            np.bincount(bins, weights=counts, minlength=self.hist.size)
            .astype(np.int64)
            .reshape(self.hist.shape)
        )
        return self

    def _merge_moments(self, n_b: np.ndarray, mean_b: np.ndarray, m2_b: np.ndarray) -> None:
        # Chan et al.'s pairwise update: stable for any split of the data.
        n_a = self.count
        n = n_a + n_b
        safe = np.maximum(n, 1)
        delta = mean_b - self.mean
        self.mean = np.where(n > 0, self.mean + delta * (n_b / safe), 0.0)
        self.m2 = self.m2 + m2_b + delta**2 * (n_a * n_b / safe)
        self.count = n

    def merge(self, other: RunningStats) -> RunningStats:
        """Add ``other``'s data into ``self`` (in place); returns self."""
        if other.dim != self.dim:
            raise StatsError(f"cannot merge stats of dim {other.dim} into dim {self.dim} ({self.name})")
        if other.grid != self.grid:
            raise StatsError(f"cannot merge stats on different histogram grids ({other.grid} vs {self.grid})")
        self._merge_moments(other.count, other.mean, other.m2)
        self.min = np.minimum(self.min, other.min)
        self.max = np.maximum(self.max, other.max)
        self.hist += other.hist
        self.frames += other.frames
        return self

    def copy(self) -> RunningStats:
        out = RunningStats(self.dim, self.grid, self.name)
        out.merge(self)
        return out

    # ------------------------------------------------------------------ results
    @property
    def std(self) -> np.ndarray:
        """Population standard deviation (ddof=0, as numpy and LeRobot)."""
        return np.sqrt(np.maximum(self.m2, 0.0) / np.maximum(self.count, 1))

    def quantile(self, q: float | Iterable[float]) -> np.ndarray:
        """Quantiles (numpy's 'linear' definition) per dimension, (len(q), D) or (D,).

        Each bracketing order statistic is located in its histogram bin and placed inside it by
        rank, so the error is below one bin width. Dimensions without valid values give 0.
        """
        qs = np.atleast_1d(np.asarray(q, np.float64))
        if ((qs < 0) | (qs > 1)).any():
            raise StatsError(f"quantiles must be in [0, 1], got {qs}")
        out = np.zeros((len(qs), self.dim))
        cum = np.cumsum(self.hist, axis=1)
        for d in np.nonzero(self.count > 0)[0]:
            n = self.count[d]
            r = qs * (n - 1)
            k0 = np.floor(r).astype(np.int64)
            k1 = np.minimum(k0 + 1, n - 1)
            f = r - k0
            v0 = self._order_stat(d, cum[d], k0)
            v1 = self._order_stat(d, cum[d], k1)
            out[:, d] = (1 - f) * v0 + f * v1
        return out if np.ndim(q) else out[0]

    def _order_stat(self, d: int, cum: np.ndarray, k: np.ndarray) -> np.ndarray:
        b = np.searchsorted(cum, k, side="right")  # first bin whose cumulative count exceeds k
        before = np.where(b > 0, cum[np.maximum(b - 1, 0)], 0)
        c = self.hist[d, b]
        lo, hi = self.grid.bin_edges(b)
        lo = np.clip(lo, self.min[d], self.max[d])
        hi = np.clip(hi, self.min[d], self.max[d])
        v = lo + (k - before + 0.5) / c * (hi - lo)
        # Values in the zero bin are |x| < min_magnitude: report them as 0; the extreme ranks are exact.
        v = np.where(b == self.grid.k, np.clip(0.0, self.min[d], self.max[d]), v)
        return np.where(k == 0, self.min[d], np.where(k == self.count[d] - 1, self.max[d], v))

    def summary(self, quantiles: Iterable[float] = (0.01, 0.99)) -> dict[str, list]:
        """``{mean, std, min, max, q01, q99, count}`` as lists (dims never valid: zeros, count 0)."""
        quantiles = tuple(quantiles)
        has = self.count > 0
        out = {
            "mean": np.where(has, self.mean, 0.0).tolist(),
            "std": np.where(has, self.std, 0.0).tolist(),
            "min": np.where(has, self.min, 0.0).tolist(),
            "max": np.where(has, self.max, 0.0).tolist(),
        }
        for q, row in zip(quantiles, self.quantile(quantiles)):
            out[quantile_key(q)] = row.tolist()
        out["count"] = self.count.tolist()
        return out

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable state, sufficient to merge later (histogram compact: `encode_hist`)."""
        flat = np.flatnonzero(self.hist)
        return _state_dict(self, flat, self.hist.reshape(-1)[flat], level=9)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "") -> RunningStats:
        label = _stats_label(d, where)
        try:
            out = cls(int(d["dim"]), Grid(**d["grid"]), str(d.get("name", "")))
            out.frames = int(d["frames"])
            out.count = np.asarray(d["count"], np.int64)
            out.mean = np.asarray(d["mean"], np.float64)
            out.m2 = np.asarray(d["m2"], np.float64)
            out.min = np.array([np.inf if v is None else v for v in d["min"]], np.float64)
            out.max = np.array([-np.inf if v is None else v for v in d["max"]], np.float64)
            bins, counts = _read_hist(d["hist"], out.dim, out.grid)
            np.add.at(out.hist.reshape(-1), bins, counts)
        except (KeyError, TypeError, ValueError, IndexError, zlib.error) as e:
            raise StatsError(f"{label}: malformed RunningStats dict: {e!r}") from e
        _check_state(out, int(out.hist.sum()), label)
        return out

    def __repr__(self) -> str:
        return f"RunningStats(dim={self.dim}, frames={self.frames}, name={self.name!r})"


@dataclass
class SparseStats:
    """One chunk's statistics (an episode's) with a sparse histogram; see :func:`sparse_stats`.

    ``bins`` are the sorted, unique occupied flat bins (``dim * grid.n_bins + bin``), ``counts``
    their counts. ``RunningStats.add`` merges it; ``to_dict`` is a RunningStats dict.
    """

    dim: int
    grid: Grid
    name: str
    frames: int
    count: np.ndarray
    mean: np.ndarray
    m2: np.ndarray
    min: np.ndarray
    max: np.ndarray
    bins: np.ndarray
    counts: np.ndarray

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.m2, 0.0) / np.maximum(self.count, 1))

    def to_dict(self) -> dict[str, Any]:
        return _state_dict(self, self.bins, self.counts)

    def pack(self) -> tuple[bytes, dict[str, Any]]:
        """(raw bytes, header): the moments as float64 and the histogram as :func:`hist_bytes`,
        for a caller that compresses many of them at once (an episode part)."""
        moments = np.stack([self.count.astype(np.float64), self.mean, self.m2, self.min, self.max])
        raw, layout = hist_bytes(self.bins, self.counts)
        head = {"name": self.name, "dim": self.dim, "grid": self.grid.to_dict(), "frames": int(self.frames)}
        return moments.astype("<f8").tobytes() + raw, {**head, "hist": layout}

    @classmethod
    def unpack(cls, raw: bytes | memoryview, head: Mapping[str, Any], where: str = "") -> SparseStats:
        """Inverse of :meth:`pack`."""
        label = where or str(head.get("name", "stats"))
        try:
            dim, grid = int(head["dim"]), Grid(**head["grid"])
            m = np.frombuffer(raw, "<f8", 5 * dim).reshape(5, dim)
            bins, counts = hist_from_bytes(memoryview(raw)[40 * dim :], head["hist"])
            if len(bins) and bins[-1] >= dim * grid.n_bins:
                raise ValueError(f"histogram bins outside {dim} x {grid.n_bins}")
            out = cls(
                dim,
                grid,
                str(head["name"]),
                int(head["frames"]),
                m[0].astype(np.int64),
                m[1].copy(),
                m[2].copy(),
                m[3].copy(),
                m[4].copy(),
                bins,
                counts,
            )
        except (KeyError, TypeError, ValueError) as e:
            raise StatsError(f"{label}: malformed packed statistics: {e!r}") from e
        _check_state(out, int(counts.sum()), label)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "") -> SparseStats:
        """A RunningStats dict (either histogram encoding) read without the dense histogram."""
        label = _stats_label(d, where)
        try:
            dim, grid = int(d["dim"]), Grid(**d["grid"])
            bins, counts = _read_hist(d["hist"], dim, grid)
            if len(bins) > 1 and not (np.diff(bins) > 0).all():  # the former lists: sort and merge
                bins, inv = np.unique(bins, return_inverse=True)
                counts = np.bincount(inv, weights=counts, minlength=len(bins)).astype(np.int64)
            out = cls(
                dim,
                grid,
                str(d.get("name", "")),
                int(d["frames"]),
                np.asarray(d["count"], np.int64),
                np.asarray(d["mean"], np.float64),
                np.asarray(d["m2"], np.float64),
                np.array([np.inf if v is None else v for v in d["min"]], np.float64),
                np.array([-np.inf if v is None else v for v in d["max"]], np.float64),
                bins,
                counts,
            )
        except (KeyError, TypeError, ValueError, IndexError, zlib.error) as e:
            raise StatsError(f"{label}: malformed RunningStats dict: {e!r}") from e
        _check_state(out, int(counts.sum()), label)
        return out


def sparse_stats(
    x: Any,
    mask: Any = None,
    *,
    ignore_nan: bool = False,
    where: str = "",
    grid: Grid = DEFAULT_GRID,
    name: str = "",
) -> SparseStats:
    """Statistics of rows ``x`` (N, D) as `RunningStats.update` computes them (same moments, same
    bins, bit for bit), with the histogram kept sparse: ``RunningStats(D).add(sparse_stats(x))``
    equals ``RunningStats(D).update(x)``."""
    x = _as_numpy(x)
    dim = x.shape[-1] if x.ndim else 0
    if dim <= 0:
        raise StatsError(f"{where or name or 'stats'}: expected shape (N, D), got {tuple(x.shape)}")
    x, valid = _prepare(x, mask, dim, ignore_nan, where or name or "stats")
    n_b, mean_b, m2_b, mn, mx = _moments(x, valid)
    bins, counts = np.unique(_flat_bins(x, valid, grid), return_counts=True)
    return SparseStats(
        dim,
        grid,
        name,
        int(x.shape[0]),
        n_b.astype(np.int64),
        mean_b,
        m2_b,
        mn,
        mx,
        bins,
        counts.astype(np.int64),
    )


def exact_summary(
    x: Any, valid: Any = None, quantiles: Iterable[float] = LEROBOT_QUANTILES
) -> dict[str, np.ndarray]:
    """Exact per-dimension min, max, mean, std (ddof 0) and quantiles (numpy's 'linear') of the
    valid values of ``x`` (N, D); dimensions without valid values give 0, count (D,) per dimension.

    Mean and std are computed as in `RunningStats` (the same float64 operations), the quantiles
    with one column sort (numpy's ``nanquantile`` loops over columns)."""
    x = _as_numpy(x).astype(np.float64, copy=False)
    if x.ndim == 1:
        x = x[:, None]
    valid = (
        np.ones(x.shape, bool) if valid is None else np.broadcast_to(_as_numpy(valid).astype(bool), x.shape)
    )
    n, mean, m2, mn, mx = _moments(x, valid)
    has = n > 0
    out = {
        "min": np.where(has, mn, 0.0),
        "max": np.where(has, mx, 0.0),
        "mean": np.where(has, mean, 0.0),
        "std": np.where(has, np.sqrt(np.maximum(m2, 0.0) / np.maximum(n, 1)), 0.0),
        "count": n,
    }
    srt = np.sort(np.where(valid, x, np.inf), axis=0)
    last = np.maximum(n - 1, 0)
    cols = np.arange(x.shape[1])
    for q in quantiles:
        r = q * last
        lo = np.floor(r).astype(np.int64)
        hi = np.minimum(lo + 1, last)
        a = np.where(has, srt[lo, cols] if len(srt) else 0.0, 0.0)
        b = np.where(has, srt[hi, cols] if len(srt) else 0.0, 0.0)
        out[quantile_key(q)] = np.where(has, _lerp(a, b, r - lo), 0.0)
    return out


def discrete_summary(
    counts: np.ndarray, values: np.ndarray, quantiles: Iterable[float] = LEROBOT_QUANTILES
) -> dict[str, np.ndarray]:
    """:func:`exact_summary` of data given as counts (D, V) of the sorted ``values`` (V,), e.g. the
    256 levels of 8-bit pixels: exact, from a bincount instead of a sort."""
    counts = np.asarray(counts, np.int64)
    values = np.asarray(values, np.float64)
    n = counts.sum(1)
    has = n > 0
    safe = np.maximum(n, 1)
    mean = (counts * values).sum(1) / safe
    var = (counts * (values[None] - mean[:, None]) ** 2).sum(1) / safe
    occupied = counts > 0
    first = np.argmax(occupied, 1)
    last_v = counts.shape[1] - 1 - np.argmax(occupied[:, ::-1], 1)
    out = {
        "min": np.where(has, values[first], 0.0),
        "max": np.where(has, values[last_v], 0.0),
        "mean": np.where(has, mean, 0.0),
        "std": np.where(has, np.sqrt(var), 0.0),
        "count": n,
    }
    cum = np.cumsum(counts, 1)
    last = np.maximum(n - 1, 0)
    for q in quantiles:
        r = q * last
        lo = np.floor(r).astype(np.int64)
        hi = np.minimum(lo + 1, last)
        a = values[
            np.minimum([np.searchsorted(c, k, side="right") for c, k in zip(cum, lo)], len(values) - 1)
        ]
        b = values[
            np.minimum([np.searchsorted(c, k, side="right") for c, k in zip(cum, hi)], len(values) - 1)
        ]
        out[quantile_key(q)] = np.where(has, _lerp(a, b, r - lo), 0.0)
    return out


def _lerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    # numpy's own formula for method="linear" (so that values equal np.quantile's bit for bit)
    diff = b - a
    out = np.asarray(a + diff * t, np.float64)
    return np.where(np.asarray(t) >= 0.5, b - diff * (1 - t), out)


def hist_bytes(bins: np.ndarray, counts: np.ndarray) -> tuple[bytes, dict[str, int]]:
    """A sparse histogram (sorted unique flat bins, counts) as raw bytes and their layout.

    Bin deltas one byte each (255: the delta follows in a second stream of uint32: jumps between
    dimensions and across gaps). Counts in the smallest width, as they are (an episode's: mostly
    1-3) or, when that is narrower, as zigzag deltas of the previous count (a merged histogram's:
    neighbouring bins of a smooth density hold similar counts), split into byte planes. After
    compression about 1 byte per occupied bin for an episode, 1.4 for a merged dataset's."""
    bins = np.asarray(bins, np.int64)
    counts = np.asarray(counts, np.int64)
    delta = np.diff(bins, prepend=0)
    if len(bins) and (bins[0] < 0 or (delta[1:] <= 0).any() or counts.min() < 0 or bins[-1] >= 2**32):
        raise StatsError("a histogram to encode needs sorted unique bins below 2^32 and counts >= 0")
    small = np.minimum(delta, 255).astype("<u1")
    big = delta[delta >= 255].astype("<u4")
    d = np.diff(counts, prepend=0)
    zig = ((d << 1) ^ (d >> 63)).astype(np.uint64)
    width_raw, width_zig = _width(counts), _width(zig)
    coded = width_zig < width_raw
    values, width = (zig, width_zig) if coded else (counts.astype(np.uint64), width_raw)
    planes = np.ascontiguousarray(values.astype(f"<u{width}").view(np.uint8).reshape(-1, width).T)
    raw = small.tobytes() + big.tobytes() + planes.tobytes()
    return raw, {"nonzero": int(len(bins)), "width": width, "escaped": int(len(big)), "delta": bool(coded)}


def _width(x: np.ndarray) -> int:
    top = int(x.max()) if len(x) else 0
    return next(w for w in (1, 2, 4, 8) if top < 2 ** (8 * w))


def hist_from_bytes(raw: bytes | memoryview, layout: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`hist_bytes`: (bins int64, counts int64)."""
    n, width, n_big = int(layout["nonzero"]), int(layout["width"]), int(layout["escaped"])
    if width not in (1, 2, 4, 8):
        raise StatsError(f"histogram count width {width} is not 1, 2, 4 or 8 bytes")
    if len(raw) != n + 4 * n_big + n * width:
        raise StatsError(f"histogram data has {len(raw)} bytes, not what {n} bins need")
    small = np.frombuffer(raw, np.uint8, n)
    delta = small.astype(np.int64)
    escaped = small == 255
    if np.count_nonzero(escaped) != n_big:
        raise StatsError(
            f"histogram data has {np.count_nonzero(escaped)} escaped deltas, its layout says {n_big}"
        )
    if n_big:
        delta[escaped] = np.frombuffer(raw, "<u4", n_big, offset=n)
    off = n + 4 * n_big
    if width == 1:
        values = np.frombuffer(raw, np.uint8, n, offset=off).astype(np.int64)
    else:
        planes = np.frombuffer(raw, np.uint8, n * width, offset=off).reshape(width, n)
        values = np.ascontiguousarray(planes.T).view(f"<u{width}").reshape(n).astype(np.int64)
    if layout.get("delta", True):
        values = np.cumsum((values >> 1) ^ -(values & 1))
    return np.cumsum(delta, out=delta), values


def encode_hist(bins: np.ndarray, counts: np.ndarray, level: int = 1) -> dict[str, Any]:
    """Sparse histogram -> compact JSON value (:func:`hist_bytes`, zlib, base64)."""
    raw, layout = hist_bytes(bins, counts)
    return {
        "encoding": HIST_ENCODING,
        **layout,
        "data": base64.b64encode(zlib.compress(raw, level)).decode("ascii"),
    }


def decode_hist(h: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`encode_hist`: (bins int64, counts int64)."""
    if h.get("encoding") != HIST_ENCODING:
        raise StatsError(f"unknown histogram encoding {h.get('encoding')!r} (want {HIST_ENCODING})")
    return hist_from_bytes(zlib.decompress(base64.b64decode(h["data"])), h)


def _read_hist(h: Any, dim: int, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(h, Mapping) and "encoding" in h:
        bins, counts = decode_hist(h)
    else:  # the former format: JSON lists of (dim, bin, count)
        bins = np.asarray(h["dim"], np.int64) * grid.n_bins + np.asarray(h["bin"], np.int64)
        counts = np.asarray(h["count"], np.int64)
    if len(bins) and (bins.min() < 0 or bins.max() >= dim * grid.n_bins or len(counts) != len(bins)):
        raise ValueError(f"histogram bins outside {dim} x {grid.n_bins}")
    return bins, counts


def _state_dict(s: Any, bins: np.ndarray, counts: np.ndarray, level: int = 1) -> dict[str, Any]:
    return {
        "format": STATS_FORMAT,
        "name": s.name,
        "dim": s.dim,
        "grid": s.grid.to_dict(),
        "frames": int(s.frames),
        "count": s.count.tolist(),
        "mean": s.mean.tolist(),
        "m2": s.m2.tolist(),
        "min": [float(v) if np.isfinite(v) else None for v in s.min],
        "max": [float(v) if np.isfinite(v) else None for v in s.max],
        "hist": encode_hist(bins, counts, level),
    }


def _stats_label(d: Mapping[str, Any], where: str) -> str:
    """The name errors give a RunningStats dict; refuses a dict of another format."""
    label = where or str(d.get("name", "stats"))
    if d.get("format") != STATS_FORMAT:
        raise StatsError(
            f"{label}: not a RunningStats dict (format {d.get('format')!r}, want {STATS_FORMAT})"
        )
    return label


def _check_state(s: Any, hist_total: int, label: str) -> None:
    for key in ("count", "mean", "m2", "min", "max"):
        if getattr(s, key).shape != (s.dim,):
            raise StatsError(f"{label}: field '{key}' has shape {getattr(s, key).shape}, want ({s.dim},)")
    if hist_total != int(s.count.sum()):
        raise StatsError(f"{label}: histogram total {hist_total} != valid count {s.count.sum()}")


def _prepare(x: Any, mask: Any, dim: int, ignore_nan: bool, label: str) -> tuple[np.ndarray, np.ndarray]:
    """(x float64 (N, D), valid (N, D)): shapes checked, non-finite valid values refused or masked."""
    x = _as_numpy(x).astype(np.float64, copy=False)
    if x.ndim == 1:
        x = x[None]
    if x.ndim != 2 or x.shape[1] != dim:
        raise StatsError(f"{label}: expected shape (N, {dim}), got {tuple(x.shape)}")
    if mask is None:
        valid = np.ones(x.shape, bool)
    else:
        m = _as_numpy(mask).astype(bool)
        if m.ndim == 1:
            m = m[None]
        if m.shape not in (x.shape, (1, dim)):
            raise StatsError(f"{label}: mask shape {np.shape(mask)} does not match values {x.shape}")
        valid = np.broadcast_to(m, x.shape)
    finite = np.isfinite(x)
    if not ignore_nan and not finite[valid].all():
        rows, cols = np.nonzero(valid & ~finite)
        raise StatsError(
            f"{label}: non-finite value in a valid slot at row {rows[0]}, dim {cols[0]} "
            f"({len(rows)} in all); mask it or pass ignore_nan=True"
        )
    return x, valid & finite


def _moments(x: np.ndarray, valid: np.ndarray):
    """Per-dimension (count, mean, M2, min, max) of the valid values (inf/-inf extrema if none)."""
    n_b = valid.sum(0)
    xz = np.where(valid, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_b = np.where(n_b > 0, xz.sum(0) / np.maximum(n_b, 1), 0.0)
    m2_b = (np.where(valid, x - mean_b, 0.0) ** 2).sum(0)
    mn = np.where(valid, x, np.inf).min(0) if len(x) else np.full(x.shape[1], np.inf)
    mx = np.where(valid, x, -np.inf).max(0) if len(x) else np.full(x.shape[1], -np.inf)
    return n_b, mean_b, m2_b, mn, mx


def _flat_bins(x: np.ndarray, valid: np.ndarray, grid: Grid) -> np.ndarray:
    rows, cols = np.nonzero(valid)
    return cols * grid.n_bins + grid.bin_index(x[rows, cols])


def quantile_key(q: float) -> str:
    """0.01 -> 'q01', 0.5 -> 'q50', 0.995 -> 'q99_5'."""
    v = round(q * 100, 6)
    return f"q{int(v):02d}" if v == int(v) else "q" + f"{v:g}".replace(".", "_")


def merge_all(stats: Iterable[RunningStats]) -> RunningStats:
    """Merge several stats into a new one (inputs untouched)."""
    stats = list(stats)
    if not stats:
        raise StatsError("merge_all needs at least one RunningStats")
    out = stats[0].copy()
    for s in stats[1:]:
        out.merge(s)
    return out


def lerobot_entry(stats: RunningStats, shape: tuple[int, ...] | None = None) -> dict[str, list]:
    """One feature's entry of LeRobot's ``meta/stats.json``.

    Keys min, max, mean, std, count (``[frames]``, a one-element list as LeRobot writes it) and
    q01, q10, q50, q90, q99. ``shape`` reshapes the per-dimension arrays, e.g. ``(3, 1, 1)`` for
    per-channel image stats as LeRobot stores them.
    """
    s = stats.summary(LEROBOT_QUANTILES)
    out: dict[str, list] = {}
    for key in ("min", "max", "mean", "std"):
        out[key] = _shaped(s[key], shape)
    out["count"] = [int(stats.frames)]
    for q in LEROBOT_QUANTILES:
        out[quantile_key(q)] = _shaped(s[quantile_key(q)], shape)
    return out


def lerobot_stats(
    features: Mapping[str, RunningStats], shapes: Mapping[str, tuple[int, ...]] | None = None
) -> dict:
    """``meta/stats.json`` content for several features: ``{feature: lerobot_entry(...)}``."""
    shapes = shapes or {}
    return {k: lerobot_entry(v, shapes.get(k)) for k, v in features.items()}


def stats_state(groups: Mapping[str, Mapping[str, RunningStats]]) -> dict[str, Any]:
    """Mergeable state of grouped stats, e.g. ``{embodiment: {feature: stats}}`` -> JSON dict."""
    return {
        "format": "innon.stats_state/1",
        "groups": {g: {f: s.to_dict() for f, s in feats.items()} for g, feats in groups.items()},
    }


def load_stats_state(d: Mapping[str, Any], where: str = "") -> dict[str, dict[str, RunningStats]]:
    """Inverse of :func:`stats_state`."""
    if d.get("format") != "innon.stats_state/1":
        raise StatsError(f"{where or 'stats state'}: unknown format {d.get('format')!r}")
    return {
        g: {f: RunningStats.from_dict(s, where=f"{where}: {g}/{f}") for f, s in feats.items()}
        for g, feats in d["groups"].items()
    }


def merge_groups(
    *groups: Mapping[str, Mapping[str, RunningStats]],
) -> dict[str, dict[str, RunningStats]]:
    """Merge grouped stats from several datasets group by group and feature by feature."""
    out: dict[str, dict[str, RunningStats]] = {}
    for g in groups:
        for name, feats in g.items():
            dst = out.setdefault(name, {})
            for f, s in feats.items():
                if f in dst:
                    dst[f].merge(s)
                else:
                    dst[f] = s.copy()
    return out


def _shaped(values: list, shape: tuple[int, ...] | None) -> list:
    return np.asarray(values).reshape(shape).tolist() if shape else values


def _as_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor, without importing torch here
        x = x.detach().cpu().numpy()
    return np.asarray(x)
