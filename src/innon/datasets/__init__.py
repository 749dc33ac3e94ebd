"""Unified datasets: LeRobot v3 writer/reader, video I/O, source converters, training pipeline.

See docs/DATASETS.md (conversion) and docs/PIPELINE.md (loading, mixtures, statistics).

The training-pipeline API is exported here, lazily (`innon._lazy.lazy_exports`), so
``import innon.datasets`` stays light (no torch, no PyAV) until a name is used::

    from innon.datasets import MixtureDataset, LoaderConfig, get_recipe

Other submodules are imported directly (`innon.datasets.lerobot`, `innon.datasets.video`, ...).
"""

from __future__ import annotations

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "loader": ("LoaderConfig", "LoaderError", "MixtureDataset"),
        "mixture": ("MixtureRecipe", "MixtureSampler", "MixtureSource", "get_recipe"),
        "normalize": ("Normalizer",),
        "stats": ("RunningStats",),
    },
)
