"""Robots <-> the human-centric space: configs, forward kinematics, IK and hand retargeting.

See docs/ROBOTS.md. Public API: `load_robot`, `list_robots`, `Robot` (`forward`, `inverse`,
`retarget`), `RobotConfig` / `load_config`, `RobotConfigError`, `AssetNotFoundError`.
Exports are lazy: `innon` discovers commands at start-up without importing torch or Pinocchio.
"""

from __future__ import annotations

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "assets": ("AssetNotFoundError", "cache_dir", "resolve_description", "search_roots"),
        "config": ("RobotConfig", "RobotConfigError", "config_from_dict", "load_config"),
        "robot": ("Robot", "list_robots", "load_robot"),
        "ik": ("IKOptions", "RetargetResult", "Retargeter"),
    },
)
