"""Finding a robot's description file without copying official files into the project.

Search order: the ``assets=`` argument (``--assets DIR``), ``$INNON_ROBOT_ASSETS`` (one or
more directories separated by ``os.pathsep``), the cache ``~/.cache/innon/robots`` (or
``$INNON_CACHE/robots``). Only when asked (``allow_download=True``, i.e. ``innon robots download
NAME``) is the description file fetched from the official URL in the config into the cache:
loading a robot never reaches the network by itself. Built-in descriptions (written for innon)
ship in the package.
"""

from __future__ import annotations

import os
import urllib.error
import urllib.request
from pathlib import Path

from innon.atomic import atomic_target

from .config import PACKAGE_ASSETS, RobotConfig


class AssetNotFoundError(FileNotFoundError):
    pass


def cache_dir() -> Path:
    root = os.environ.get("INNON_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "innon") / "robots"


def search_roots(assets: str | Path | None = None) -> list[Path]:
    roots: list[Path] = []
    if assets is not None:
        roots.append(Path(assets).expanduser())
    env = os.environ.get("INNON_ROBOT_ASSETS", "")
    roots += [Path(p).expanduser() for p in env.split(os.pathsep) if p]
    roots.append(cache_dir())
    return roots


def download(url: str, dest: Path, timeout: float = 20.0) -> Path:
    """Fetch one file atomically (temp name, then rename; the temporary is removed on failure)."""
    with atomic_target(dest) as tmp, urllib.request.urlopen(url, timeout=timeout) as r:  # noqa: S310 (URL from a config)
        tmp.write_bytes(r.read())
    return dest


def resolve_description(
    config: RobotConfig, assets: str | Path | None = None, allow_download: bool = False
) -> Path:
    d = config.description
    if d.builtin:
        p = PACKAGE_ASSETS / d.path
        if not p.is_file():
            raise AssetNotFoundError(f"{config.source}: built-in description {p} is missing from the package")
        return p
    roots = search_roots(assets)
    for r in roots:
        p = r / d.path
        if p.is_file():
            return p
    tried = [str(r / d.path) for r in roots]
    if not d.url:
        reason = "no download URL in the config (description.url)"
    elif not allow_download:
        reason = f"fetch it once from {d.url} with `innon robots download {config.name}`"
    if allow_download and d.url:
        dest = cache_dir() / d.path
        try:
            # Kinematics needs only the description file; meshes are optional (display warns).
            return download(d.url, dest)
        except (urllib.error.URLError, OSError, TimeoutError) as e:
            reason = f"download from {d.url} failed: {e}"
    raise AssetNotFoundError(
        f"robot '{config.name}' ({config.source}): description '{d.path}' not found. Searched: "
        + "; ".join(tried)
        + f". {reason}. Official source: {d.repository} {d.repository_path}. "
        "Give --assets DIR (assets=...) or set INNON_ROBOT_ASSETS to a folder holding it."
    )
