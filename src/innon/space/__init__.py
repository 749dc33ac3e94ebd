"""The unified human-centric state-action space (v1). See docs/SPACE.md.

Public API: the layout (`layout`, `DIM`, `SLOTS`), the structured form
(`HumanCentricState`) with its exact flat conversion, frame builders from raw tracking,
rotations, SE(3) helpers and resampling. Exports are lazy (`innon._lazy.lazy_exports`).
"""

from __future__ import annotations

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "errors": ("SpaceError",),
        "frames": (
            "ARKIT_CAMERA_TO_HEAD",
            "ARKIT_TO_ZUP",
            "LANDMARKS",
            "arkit_to_zup",
            "episode_world_frame",
            "gripper_distance",
            "wrist_frame_from_landmarks",
        ),
        "layout": ("DIM", "FINGERS", "SIDES", "SLOT", "SLOTS"),
        "resample": (
            "CONTROL_RATE_HZ",
            "nearest_indices",
            "resample_mask",
            "resample_poses",
            "resample_vectors",
            "uniform_times",
        ),
        "rotations": (
            "matrix_to_rot6d",
            "matrix_to_rot6d_rows",
            "relative_angle",
            "rot6d_rows_to_matrix",
            "rot6d_to_matrix",
            "rotation_angle",
            "so3_exp",
            "so3_log",
        ),
        "se3": ("compose", "inverse", "make_pose", "relative", "transform_points"),
        "state": (
            "HumanCentricState",
            "mask_from_parts",
            "state_from_landmarks",
            "state_from_world",
            "to_episode_world",
        ),
    },
    modules=("layout",),
)
