"""The unified human-centric state-action space (v1). See docs/SPACE.md.

Public API: the layout (`layout`, `DIM`, `SLOTS`), the structured form
(`HumanCentricState`) with its exact flat conversion, frame builders from raw tracking,
rotations, SE(3) helpers and resampling.
"""

from . import layout
from .errors import SpaceError
from .frames import (
    ARKIT_CAMERA_TO_HEAD,
    ARKIT_TO_ZUP,
    LANDMARKS,
    arkit_to_zup,
    episode_world_frame,
    gripper_distance,
    wrist_frame_from_landmarks,
)
from .layout import DIM, FINGERS, SIDES, SLOT, SLOTS
from .resample import (
    CONTROL_RATE_HZ,
    nearest_indices,
    resample_mask,
    resample_poses,
    resample_vectors,
    uniform_times,
)
from .rotations import (
    matrix_to_rot6d,
    matrix_to_rot6d_rows,
    relative_angle,
    rot6d_rows_to_matrix,
    rot6d_to_matrix,
    rotation_angle,
    so3_exp,
    so3_log,
)
from .se3 import compose, inverse, make_pose, relative, transform_points
from .state import (
    HumanCentricState,
    mask_from_parts,
    state_from_landmarks,
    state_from_world,
    to_episode_world,
)

__all__ = [
    "ARKIT_CAMERA_TO_HEAD",
    "ARKIT_TO_ZUP",
    "CONTROL_RATE_HZ",
    "DIM",
    "FINGERS",
    "LANDMARKS",
    "SIDES",
    "SLOT",
    "SLOTS",
    "HumanCentricState",
    "SpaceError",
    "arkit_to_zup",
    "compose",
    "episode_world_frame",
    "gripper_distance",
    "inverse",
    "layout",
    "make_pose",
    "mask_from_parts",
    "matrix_to_rot6d",
    "matrix_to_rot6d_rows",
    "nearest_indices",
    "relative",
    "relative_angle",
    "resample_mask",
    "resample_poses",
    "resample_vectors",
    "rot6d_rows_to_matrix",
    "rot6d_to_matrix",
    "rotation_angle",
    "so3_exp",
    "so3_log",
    "state_from_landmarks",
    "state_from_world",
    "to_episode_world",
    "transform_points",
    "uniform_times",
    "wrist_frame_from_landmarks",
]
