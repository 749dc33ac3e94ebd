"""Robots <-> the human-centric space: configs, forward kinematics, IK and hand retargeting.

See docs/ROBOTS.md. Public API: `load_robot`, `list_robots`, `Robot` (`forward`, `inverse`,
`retarget`), `RobotConfig` / `load_config`, `RobotConfigError`, `AssetNotFoundError`.
"""

from .assets import AssetNotFoundError, cache_dir, resolve_description, search_roots
from .config import RobotConfig, RobotConfigError, config_from_dict, load_config
from .robot import Robot, list_robots, load_robot

__all__ = [
    "AssetNotFoundError",
    "Robot",
    "RobotConfig",
    "RobotConfigError",
    "cache_dir",
    "config_from_dict",
    "list_robots",
    "load_config",
    "load_robot",
    "resolve_description",
    "search_roots",
]
