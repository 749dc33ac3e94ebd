"""Per-embodiment normalisation of states and actions, with exact inverses (numpy and torch).

Modes (as openpi):
- ``zscore``:   y = (x - mean) / (std + eps)
- ``quantile``: y = 2 (x - q01) / (q99 - q01 + eps) - 1   (q01 -> -1, q99 -> +1; not clipped, so
  the inverse is exact)

Every scale (``std + eps``, or the half range ``(q99 - q01 + eps) / 2``) is at least a minimum per
slot (:func:`default_min_scale`: 1 cm for positions, 0.01 for 6D rotation entries, 5 mm for
fingertips and grippers): a slot that barely varies in the data (a robot's fixed head) would
otherwise turn sub-millimetre noise into hundreds. The minima are saved with the statistics.

Masked slots (mask False) pass through untouched in both directions, and dimensions that were
never valid for an embodiment (count 0, e.g. the fingertips of a parallel-gripper robot) are
left as they are. A batch may mix embodiments: pass one name, or a sequence of names / an int
array of embodiment indices (``Normalizer.embodiments`` order), one per batch element.

The normaliser is saved as JSON (``save``/``load``) so that a checkpoint carries the exact
statistics it was trained with. See docs/PIPELINE.md.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from innon.atomic import write_text
from innon.space import layout

from .stats import RunningStats

Mode = Literal["zscore", "quantile"]
FORMAT = "innon.normalizer/1"
_KEYS = ("mean", "std", "q01", "q99", "count")


class NormalizeError(ValueError):
    """Unknown embodiment or feature, bad shapes, malformed normaliser file."""


# Per-unit floors of the scale for the 59-d layout's slots (see the module docstring).
_MIN_SCALE_POSITION = 0.01  # m
_MIN_SCALE_ROTATION = 0.01  # 6D entry, ~0.6 degrees
_MIN_SCALE_FINGERS = 0.005  # m: fingertips relative to the wrist, gripper widths
# Features of another width (not the 59-d space) get one floor for every dimension.
MIN_SCALE_OTHER = 1e-3


def default_min_scale(dim: int) -> np.ndarray:
    """The smallest scale of each of ``dim`` slots: per slot of the 59-d layout, else uniform."""
    if dim != layout.DIM:
        return np.full(dim, MIN_SCALE_OTHER)
    out = np.empty(dim)
    for slot in layout.SLOTS:
        if "fingertips" in slot.name or "gripper" in slot.name:
            out[slot.slice] = _MIN_SCALE_FINGERS
        elif slot.name.endswith("rotation_6d"):
            out[slot.slice] = _MIN_SCALE_ROTATION
        else:
            out[slot.slice] = _MIN_SCALE_POSITION
    return out


@dataclass(frozen=True)
class FeatureStats:
    """The statistics normalisation needs for one feature of one embodiment (each (D,))."""

    mean: tuple[float, ...]
    std: tuple[float, ...]
    q01: tuple[float, ...]
    q99: tuple[float, ...]
    count: tuple[int, ...]

    @classmethod
    def from_summary(cls, s: Mapping[str, Sequence[float]], where: str = "") -> FeatureStats:
        missing = [k for k in _KEYS if k not in s]
        if missing:
            raise NormalizeError(f"{where or 'stats'}: missing {missing} (have {sorted(s)})")
        vals = {k: tuple(float(v) for v in np.asarray(s[k]).reshape(-1)) for k in _KEYS}
        dims = {len(v) for v in vals.values()}
        if len(dims) != 1:
            raise NormalizeError(f"{where or 'stats'}: mean/std/q01/q99/count lengths differ: {dims}")
        vals["count"] = tuple(int(c) for c in vals["count"])
        return cls(**vals)

    @classmethod
    def from_running(cls, rs: RunningStats) -> FeatureStats:
        return cls.from_summary(rs.summary((0.01, 0.99)))

    @property
    def dim(self) -> int:
        return len(self.mean)

    def to_dict(self) -> dict[str, list]:
        return {k: list(getattr(self, k)) for k in _KEYS}


class Normalizer:
    """Normalise and unnormalise features per embodiment.

    ``Normalizer({"human": {"action": FeatureStats, "observation.state": ...}, ...}, mode="quantile")``
    """

    def __init__(
        self,
        stats: Mapping[str, Mapping[str, FeatureStats]],
        mode: Mode = "quantile",
        eps: float = 1e-6,
        min_scale: Mapping[str, Sequence[float]] | None = None,
    ):
        if mode not in ("zscore", "quantile"):
            raise NormalizeError(f"unknown normalisation mode {mode!r} (zscore or quantile)")
        if not stats:
            raise NormalizeError("a Normalizer needs statistics for at least one embodiment")
        self.mode: Mode = mode
        self.eps = float(eps)
        self.stats = {e: dict(f) for e, f in stats.items()}
        self.embodiments: tuple[str, ...] = tuple(sorted(self.stats))
        features = set().union(*(f.keys() for f in self.stats.values()))
        unknown = sorted(set(min_scale or {}) - features)
        if unknown:
            raise NormalizeError(
                f"min_scale for features without statistics: {unknown} (have {sorted(features)})"
            )
        # (E, D) tables per feature: offset and scale, y = (x - offset) / scale * a + b.
        self._tables: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.min_scale: dict[str, np.ndarray] = {}
        for feat in sorted(features):
            dims = {f[feat].dim for f in self.stats.values() if feat in f}
            if len(dims) != 1:
                raise NormalizeError(f"feature {feat!r} has different dims across embodiments: {dims}")
            (d,) = dims
            floor = np.asarray((min_scale or {}).get(feat, default_min_scale(d)), np.float64)
            if floor.shape != (d,) or not np.all(np.isfinite(floor)) or np.any(floor <= 0):
                raise NormalizeError(f"feature {feat!r}: min_scale must be {d} positive numbers")
            self.min_scale[feat] = floor
            offset = np.zeros((len(self.embodiments), d))
            scale = np.ones((len(self.embodiments), d))
            known = np.zeros((len(self.embodiments), d), bool)
            for i, e in enumerate(self.embodiments):
                fs = self.stats[e].get(feat)
                if fs is None:
                    continue
                has = np.asarray(fs.count) > 0
                if mode == "zscore":
                    off, sc = np.asarray(fs.mean), np.asarray(fs.std) + self.eps
                else:
                    # Map [q01, q99] to [-1, 1]: offset = centre, scale = half range.
                    q01, q99 = np.asarray(fs.q01), np.asarray(fs.q99)
                    off, sc = (q01 + q99) / 2 + self.eps / 2, (q99 - q01 + self.eps) / 2
                if not (np.all(np.isfinite(off[has])) and np.all(np.isfinite(sc[has]))):
                    bad = int(np.flatnonzero(has & ~(np.isfinite(off) & np.isfinite(sc)))[0])
                    raise NormalizeError(f"{e}/{feat}: non-finite statistics (first at dim {bad})")
                offset[i] = np.where(has, off, 0.0)
                scale[i] = np.where(has, np.maximum(sc, floor), 1.0)
                known[i] = has
            self._tables[feat] = (offset, scale, known)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_running(
        cls,
        groups: Mapping[str, Mapping[str, RunningStats]],
        mode: Mode = "quantile",
        eps: float = 1e-6,
        min_scale: Mapping[str, Sequence[float]] | None = None,
    ) -> Normalizer:
        """From ``{embodiment: {feature: RunningStats}}`` (e.g. merged over datasets)."""
        return cls(
            {e: {f: FeatureStats.from_running(s) for f, s in feats.items()} for e, feats in groups.items()},
            mode,
            eps,
            min_scale,
        )

    @property
    def features(self) -> tuple[str, ...]:
        return tuple(self._tables)

    def embodiment_index(self, name: str) -> int:
        try:
            return self.embodiments.index(name)
        except ValueError:
            raise NormalizeError(
                f"no normalisation statistics for embodiment {name!r} (have {list(self.embodiments)})"
            ) from None

    # ------------------------------------------------------------------ apply
    def normalize(self, x, embodiment, feature: str = "action", mask=None):
        """Normalise ``x`` (..., D), numpy or torch; leading dim is the batch when embodiments vary."""
        return self._apply(x, embodiment, feature, mask, inverse=False)

    def unnormalize(self, y, embodiment, feature: str = "action", mask=None):
        """Exact inverse of :meth:`normalize`."""
        return self._apply(y, embodiment, feature, mask, inverse=True)

    def _apply(self, x, embodiment, feature, mask, inverse):
        if feature not in self._tables:
            raise NormalizeError(f"no statistics for feature {feature!r} (have {list(self._tables)})")
        offset, scale, known = self._tables[feature]
        d = offset.shape[1]
        if x.shape[-1] != d:
            raise NormalizeError(f"{feature}: last dim {x.shape[-1]} != {d}")
        idx = self._indices(embodiment)
        is_torch = hasattr(x, "detach")
        if isinstance(idx, int):
            off, sc, kn = offset[idx], scale[idx], known[idx]
        else:
            if len(idx) != x.shape[0]:
                raise NormalizeError(f"{len(idx)} embodiments given for a batch of {x.shape[0]}")
            extra = (1,) * (x.ndim - 2)
            off = offset[idx].reshape(len(idx), *extra, d)
            sc = scale[idx].reshape(len(idx), *extra, d)
            kn = known[idx].reshape(len(idx), *extra, d)
        if is_torch:
            import torch

            dt = x.dtype if x.is_floating_point() else torch.float32
            off = torch.as_tensor(off, dtype=dt, device=x.device)
            sc = torch.as_tensor(sc, dtype=dt, device=x.device)
            kn = torch.as_tensor(kn, device=x.device)
            keep = kn if mask is None else kn & torch.as_tensor(mask, device=x.device).bool()
            y = x * sc + off if inverse else (x - off) / sc
            return torch.where(keep, y, x)
        x = np.asarray(x)
        dt = x.dtype if x.dtype.kind == "f" else np.float32
        keep = kn if mask is None else kn & np.asarray(mask, bool)
        # Compute in float64, return in the input's float type (float32 stays float32).
        xd = x.astype(np.float64)
        y = xd * sc + off if inverse else (xd - off) / sc
        return np.where(keep, y, xd).astype(dt)

    def _indices(self, embodiment):
        if isinstance(embodiment, str):
            return self.embodiment_index(embodiment)
        if hasattr(embodiment, "detach"):
            embodiment = embodiment.detach().cpu().numpy()
        arr = np.asarray(embodiment)
        if arr.ndim == 0:
            return int(arr) if np.issubdtype(arr.dtype, np.integer) else self.embodiment_index(str(arr))
        if np.issubdtype(arr.dtype, np.integer):
            if arr.size and (arr.min() < 0 or arr.max() >= len(self.embodiments)):
                raise NormalizeError(f"embodiment index out of range 0..{len(self.embodiments) - 1}")
            return arr.astype(np.int64)
        return np.array([self.embodiment_index(str(e)) for e in arr], np.int64)

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "mode": self.mode,
            "eps": self.eps,
            "min_scale": {f: v.tolist() for f, v in self.min_scale.items()},
            "embodiments": {e: {f: s.to_dict() for f, s in feats.items()} for e, feats in self.stats.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "normalizer") -> Normalizer:
        if d.get("format") != FORMAT:
            raise NormalizeError(f"{where}: not a normaliser (format {d.get('format')!r}, want {FORMAT})")
        try:
            stats = {
                e: {f: FeatureStats.from_summary(s, where=f"{where}: {e}/{f}") for f, s in feats.items()}
                for e, feats in d["embodiments"].items()
            }
            mode, eps = d["mode"], d["eps"]
        except KeyError as e:
            raise NormalizeError(f"{where}: missing key {e}") from e
        try:
            # files written before the minima existed get the defaults (docs/PIPELINE.md)
            return cls(stats, mode, eps, d.get("min_scale"))
        except NormalizeError as e:
            raise NormalizeError(f"{where}: {e}") from None

    def save(self, path) -> Path:
        """Write JSON atomically (temp name, then rename)."""
        return write_text(path, json.dumps(self.to_dict(), indent=1, allow_nan=False))

    @classmethod
    def load(cls, path) -> Normalizer:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise NormalizeError(f"{path}: normaliser file not found") from None
        except json.JSONDecodeError as e:
            raise NormalizeError(f"{path}: not valid JSON: {e}") from e
        return cls.from_dict(d, where=str(path))

    def __repr__(self) -> str:
        return f"Normalizer(mode={self.mode!r}, embodiments={list(self.embodiments)}, features={list(self.features)})"
