"""Building the space's frames from raw tracking.

- ARKit (EgoDex, Vision Pro) is y-up: `ARKIT_TO_ZUP` re-expresses its world z-up
  (x forward, y left), the same change of basis OpenTeleVision/HAT call Y2Z.
- An ARKit camera looks along -z with y up and x right; `ARKIT_CAMERA_TO_HEAD` turns it
  into the head frame H (x forward, y left, z up).
- The per-episode world W: z up, origin at the first head position, x along the first
  head forward direction projected onto the horizontal plane.
- The canonical wrist frame comes from landmarks only (see `wrist_frame_from_landmarks`).
"""

from __future__ import annotations

import numpy as np

from . import _backend as B
from .layout import FINGERS
from .rotations import yaw_rotation
from .se3 import make_pose, pose_from_parts

ARKIT_TO_ZUP = np.array(
    [[0.0, 0.0, -1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
ARKIT_CAMERA_TO_HEAD = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

# The landmark order that `state_from_landmarks` and the converters share.
LANDMARKS = ("wrist", "index_mcp", "middle_mcp", "little_mcp") + tuple(f"{f}_tip" for f in FINGERS)
WRIST, INDEX_MCP, MIDDLE_MCP, LITTLE_MCP = 0, 1, 2, 3
TIPS = slice(4, 9)


def arkit_to_zup(T_or_points, points: bool = False):
    """Re-express ARKit (y-up) world poses (..., 4, 4) or points (..., 3) in a z-up world."""
    x = np.asarray(T_or_points, dtype=np.float64)
    if points:
        return x @ ARKIT_TO_ZUP[:3, :3].T
    return ARKIT_TO_ZUP @ x


def episode_world_frame(head_poses: np.ndarray, head_valid: np.ndarray | None = None) -> np.ndarray:
    """T_W_from_src (4, 4) for head poses (T, 4, 4) given in any gravity-aligned z-up frame.

    The first valid head pose defines the origin and the yaw. If the head looks straight up or
    down, its up axis (z) projected horizontally stands in for the forward axis.
    """
    head_poses = np.asarray(head_poses, dtype=np.float64)
    if head_valid is None:
        head_valid = np.isfinite(head_poses).all(axis=(-1, -2))
    if not np.any(head_valid):
        raise ValueError("no valid head pose in the episode: cannot define its world frame")
    first = head_poses[int(np.argmax(head_valid))]
    fwd = first[:3, 0].copy()
    if np.hypot(fwd[0], fwd[1]) < 1e-6:
        fwd = first[:3, 2] * np.sign(-fwd[2])
    yaw = np.arctan2(fwd[1], fwd[0])
    R = yaw_rotation(-yaw)
    return make_pose(R, -R @ first[:3, 3])


def wrist_frame_from_landmarks(wrist, index_mcp, middle_mcp, little_mcp, side: str):
    """Canonical wrist frames (..., 4, 4) from landmark positions (..., 3), numpy or torch.

    x: wrist -> middle MCP; z: palm normal, out of the palm (the side the fingers close
    towards), from the index-little MCP line; y = z × x. Left and right hands mirror, so the
    normal's sign depends on ``side``.
    """
    x = middle_mcp - wrist
    x = x / B.norm(x)
    across = index_mcp - little_mcp
    n = B.cross(across, x) if side == "right" else B.cross(x, across)
    n = n - (n * x).sum(-1)[..., None] * x
    z = n / B.norm(n)
    y = B.cross(z, x)
    R = B.stack([x, y, z], axis=-1)
    return pose_from_parts(R, wrist)


def gripper_distance(tips):
    """(..., 5, 3) fingertips -> (...,) thumb-index distance."""
    return B.norm(tips[..., 0, :] - tips[..., 1, :], keepdims=False)
