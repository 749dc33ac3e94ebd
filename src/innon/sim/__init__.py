"""MuJoCo simulation and rendering: scenes from robot descriptions, side-by-side retargeting
videos, a tabletop scene with human-hand and robot head-camera views, and the robot interface
(`RobotInterface`) with its MuJoCo implementation (`MujocoRobot`). See docs/SIM.md.

Set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing for offscreen rendering.
"""

from .camera import HEAD_CAMERA, HEAD_TO_CAMERA, CameraSpec, head_to_camera_pose
from .description import DescriptionError, MissingMeshWarning, load_description, prepare_urdf
from .render import read_mp4, render_trajectories, renderer, write_mp4
from .scene import RobotSource, Scene, SceneConfig, build_scene, robot_source
from .tabletop import (
    TableObject,
    TabletopConfig,
    add_tabletop,
    build_human_scene,
    hand_primitives,
    render_human,
    room_from_world,
)

__all__ = [
    "HEAD_CAMERA",
    "HEAD_TO_CAMERA",
    "CameraSpec",
    "DescriptionError",
    "MissingMeshWarning",
    "RobotSource",
    "Scene",
    "SceneConfig",
    "TableObject",
    "TabletopConfig",
    "add_tabletop",
    "build_human_scene",
    "build_scene",
    "hand_primitives",
    "head_to_camera_pose",
    "load_description",
    "prepare_urdf",
    "read_mp4",
    "render_human",
    "render_trajectories",
    "renderer",
    "robot_source",
    "room_from_world",
    "write_mp4",
]
