"""MuJoCo simulation and rendering: scenes from robot descriptions, side-by-side retargeting
videos, a tabletop scene with human-hand and robot head-camera views, and the robot interface
(`RobotInterface`) with its MuJoCo implementation (`MujocoRobot`). See docs/SIM.md.

Set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing for offscreen rendering.
"""

from __future__ import annotations

import os

from innon._lazy import lazy_exports

# MuJoCo picks its GL backend at import: default to headless EGL unless a display is available
# or the user chose one (MUJOCO_GL=egl|osmesa|glfw).
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "camera": ("HEAD_CAMERA", "HEAD_TO_CAMERA", "CameraSpec", "head_to_camera_pose"),
        "description": ("DescriptionError", "MissingMeshWarning", "load_description", "prepare_urdf"),
        "render": ("read_mp4", "render_trajectories", "renderer", "write_mp4"),
        "scene": ("RobotSource", "Scene", "SceneConfig", "build_scene", "robot_source"),
        "tabletop": (
            "TableObject",
            "TabletopConfig",
            "add_tabletop",
            "build_human_scene",
            "hand_primitives",
            "render_human",
            "room_from_world",
        ),
        "interface": ("MujocoRobot", "MujocoRobotConfig", "RobotInterface"),
    },
)
