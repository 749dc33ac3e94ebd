"""Lazy package exports, the one way a stage's `__init__` exports its API: `innon` discovers every
stage's commands at start-up, so a stage's `__init__` must not import torch, transformers or mujoco
(nor anything else) until a name is actually used."""

from __future__ import annotations

import importlib
import sys


def lazy_exports(package: str, exports: dict[str, tuple[str, ...]], modules: tuple[str, ...] = ()):
    """-> (__getattr__, __all__) for ``package`` exporting ``{submodule: names}`` and the submodules
    ``modules`` themselves, each imported on first use (and then kept as a package attribute); the
    package's ``dir()`` lists them from the start."""
    where = {name: mod for mod, names in exports.items() for name in names}
    names = sorted(set(where) | set(modules))
    module = sys.modules[package]

    def __getattr__(name: str):
        if name in modules:
            return importlib.import_module(f"{package}.{name}")
        if name in where:
            value = getattr(importlib.import_module(f"{package}.{where[name]}"), name)
            setattr(module, name, value)  # resolve once
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(vars(module)) | set(names))

    module.__dir__ = __dir__
    return __getattr__, names
