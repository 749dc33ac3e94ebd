"""Camera conventions between the human-centric head frame and MuJoCo cameras.

- Head frame H (the space's convention): x forward (the looking direction), y left, z up.
- A MuJoCo camera C looks along its -z axis, with y up and x to the right of the image.

So a camera placed at the head sees what the head sees when R_H_C has columns
C_x = -H_y, C_y = H_z, C_z = -H_x (`HEAD_TO_CAMERA`). Pixel (u, v) of a point p_H in front
of the head (p_H.x > 0), for an image W x H with vertical field of view fovy:
f = (H/2) / tan(fovy/2), u = W/2 - f * y/x, v = H/2 - f * z/x (u right, v down).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

# R_H_C: columns are the camera's axes expressed in the head frame.
HEAD_TO_CAMERA = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera: image size (pixels) and vertical field of view (degrees)."""

    width: int = 320
    height: int = 240
    fovy: float = 70.0

    @property
    def focal(self) -> float:
        return (self.height / 2) / np.tan(np.deg2rad(self.fovy) / 2)

    def intrinsics(self) -> np.ndarray:
        """(3, 3) K for pixel coordinates with u right, v down, centre at (W/2, H/2)."""
        f = self.focal
        return np.array([[f, 0.0, self.width / 2], [0.0, f, self.height / 2], [0.0, 0.0, 1.0]])

    def dataset_camera(self):
        """This camera as `innon.datasets.common.Camera` (for `project_keypoints`): its pixel
        centres sit at integers, ours at i + 0.5 (pixel i covers [i, i + 1)), hence cx, cy - 0.5."""
        from innon.datasets.common import Camera

        K = self.intrinsics()
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
        return Camera(K=K, height=self.height, width=self.width)

    def project(self, points_H: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the head frame -> pixels (..., 2); NaN behind the camera or off-image."""
        p = np.asarray(points_H, dtype=np.float64)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.width / 2 - self.focal * y / x
            v = self.height / 2 - self.focal * z / x
        ok = (x > 1e-6) & (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)
        uv = np.stack([u, v], axis=-1)
        uv[~ok] = np.nan
        return uv


HEAD_CAMERA = CameraSpec()  # the unified dataset's head image: 240 x 320


def head_to_camera_pose(T_W_H: np.ndarray) -> np.ndarray:
    """Head poses (..., 4, 4) in W -> MuJoCo camera poses (..., 4, 4) in W (batched)."""
    T = np.array(T_W_H, dtype=np.float64, copy=True)
    T[..., :3, :3] = T[..., :3, :3] @ HEAD_TO_CAMERA
    return T


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> MuJoCo quaternions (..., 4) (w, x, y, z)."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 9)
    out = np.empty((flat.shape[0], 4))
    for i, r in enumerate(flat):  # mju_mat2Quat is per matrix; these are tiny
        mujoco.mju_mat2Quat(out[i], r)
    return out.reshape(R.shape[:-2] + (4,))


def set_free_camera(model: mujoco.MjModel, data: mujoco.MjData, name: str, T_W_C: np.ndarray) -> None:
    """Place a world-fixed camera at camera pose ``T_W_C`` (after kinematics, before rendering)."""
    cam = model.camera(name).id
    data.cam_xpos[cam] = T_W_C[:3, 3]
    data.cam_xmat[cam] = T_W_C[:3, :3].reshape(-1)
