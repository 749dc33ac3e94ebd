"""Unified datasets: LeRobot v3 writer/reader, video I/O, source converters, training pipeline.

See docs/DATASETS.md (conversion) and docs/PIPELINE.md (loading, mixtures, statistics).

The training-pipeline API is exported here, resolved lazily on first access, so
``import innon.datasets`` stays light (no torch, no PyAV) until a name is used::

    from innon.datasets import MixtureDataset, LoaderConfig, get_recipe

Other submodules are imported directly (`innon.datasets.lerobot`, `innon.datasets.video`, ...).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS = {
    "MixtureDataset": "loader",
    "LoaderConfig": "loader",
    "LoaderError": "loader",
    "MixtureRecipe": "mixture",
    "MixtureSource": "mixture",
    "MixtureSampler": "mixture",
    "get_recipe": "mixture",
    "Normalizer": "normalize",
    "RunningStats": "stats",
}

__all__ = [
    "LoaderConfig",
    "LoaderError",
    "MixtureDataset",
    "MixtureRecipe",
    "MixtureSampler",
    "MixtureSource",
    "Normalizer",
    "RunningStats",
    "get_recipe",
]

if TYPE_CHECKING:
    from .loader import LoaderConfig, LoaderError, MixtureDataset
    from .mixture import MixtureRecipe, MixtureSampler, MixtureSource, get_recipe
    from .normalize import Normalizer
    from .stats import RunningStats


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # resolve once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
