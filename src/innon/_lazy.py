"""Lazy package exports: `innon` discovers every stage's commands at start-up, so a stage's
`__init__` must not import torch, transformers or mujoco until a name is actually used."""

from __future__ import annotations

import importlib


def lazy_exports(package: str, exports: dict[str, tuple[str, ...]]):
    """-> (__getattr__, __all__) for ``package`` exporting ``{submodule: names}`` on first use."""
    where = {name: mod for mod, names in exports.items() for name in names}

    def __getattr__(name: str):
        if name in where:
            return getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__, sorted(where)
