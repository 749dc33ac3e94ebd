from __future__ import annotations

import numpy as np
import pytest

from innon.sim import (
    HEAD_CAMERA,
    HEAD_TO_CAMERA,
    CameraSpec,
    build_human_scene,
    head_to_camera_pose,
    render_human,
)
from innon.sim.tabletop import SKIN, hand_primitives, room_from_world
from innon.space.example import example_tracking
from innon.space.state import to_episode_world


def test_head_to_camera_convention():
    R = HEAD_TO_CAMERA
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ [0, 0, -1], [1, 0, 0])  # the camera looks along -z = head x (forward)
    assert np.allclose(R @ [0, 1, 0], [0, 0, 1])  # image up = head z (up)
    assert np.allclose(R @ [1, 0, 0], [0, -1, 0])  # image right = head -y (right)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = [[0, 0, 1], [1, 2, 3], [0, 0, 0]]
    C = head_to_camera_pose(T)
    assert C.shape == (3, 4, 4) and np.allclose(C[:, :3, :3], R) and np.allclose(C[:, :3, 3], T[:, :3, 3])


def test_projection_pixels():
    cam = CameraSpec(width=320, height=240, fovy=70.0)
    uv = cam.project(np.array([[1.0, 0, 0], [1.0, 0.1, 0], [1.0, 0, 0.1], [-1.0, 0, 0], [1.0, 5.0, 0]]))
    assert np.allclose(uv[0], [160, 120])
    assert uv[1, 0] < 160 and uv[1, 1] == pytest.approx(120)  # left of the head: left in the image
    assert uv[2, 1] < 120  # above: up in the image (v grows downwards)
    assert np.isnan(uv[3]).all() and np.isnan(uv[4]).all()  # behind, off-image
    K = cam.intrinsics()
    p = np.array([1.0, 0.1, 0.05])
    c = HEAD_TO_CAMERA.T @ p  # camera coordinates (x right, y up, z back)
    hom = K @ np.array([c[0], -c[1], -c[2]])  # OpenCV-style (x right, y down, z forward)
    assert np.allclose(hom[:2] / hom[2], cam.project(p))


@pytest.fixture(scope="module")
def human():
    tr = example_tracking(12)
    _, head_W, lm_W, _ = to_episode_world(tr.head, tr.landmarks)
    return head_W[[0, 8]], lm_W[[0, 8]]


@pytest.fixture(scope="module")
def human_scene():
    return build_human_scene()


def test_hand_primitives_batched_and_nan_safe(human):
    _, lm = human
    ends, radii, spheres = hand_primitives(lm)
    assert ends.shape[:2] == (2, radii.shape[0]) and ends.shape[2:] == (2, 3)
    assert spheres.shape[0] == 2 and spheres.shape[2] == 4 and np.isfinite(ends).all()
    bad = lm.copy()
    bad[:, 0] = np.nan
    ends, _, _ = hand_primitives(bad)
    half = ends.shape[1] // 2
    assert np.isnan(ends[:, :half]).any(axis=(-1, -2)).all() and np.isfinite(ends[:, half:]).all()


def test_human_view_draws_hands_where_the_camera_model_projects_them(human, human_scene):
    head_W, lm_W = human
    frames = render_human(human_scene, head_W, lm_W)
    assert frames.shape == (2, 240, 320, 3) and frames.reshape(-1, 3).std(0).max() > 10
    empty = render_human(human_scene, head_W, np.full_like(lm_W, np.nan))  # no hands: never a crash
    hands = np.abs(frames.astype(int) - empty.astype(int)).max(-1) > 30
    assert 0.01 < hands.mean() < 0.5
    # the middle MCP of each hand projects onto a skin-coloured pixel
    T_R_W = room_from_world()
    for t in range(2):
        head_R = T_R_W @ head_W[t]
        for side in range(2):
            p_R = T_R_W[:3, :3] @ lm_W[t, side, 2] + T_R_W[:3, 3]
            p_H = head_R[:3, :3].T @ (p_R - head_R[:3, 3])
            u, v = HEAD_CAMERA.project(p_H)
            assert np.isfinite(u), "the example's hands are in view"
            patch = hands[t, int(v) - 2 : int(v) + 3, int(u) - 2 : int(u) + 3]
            assert patch.mean() > 0.5, (t, side, u, v)
            pix = frames[t, int(v), int(u)].astype(float)
            assert pix[0] > pix[2]  # skin: more red than blue
    assert SKIN[0] > SKIN[2]


def test_bad_human_inputs_are_reported(human_scene):
    with pytest.raises(ValueError, match="landmarks"):
        render_human(human_scene, np.tile(np.eye(4), (2, 1, 1)), np.zeros((3, 2, 9, 3)))


def test_dataset_camera_agrees_with_the_datasets_keypoint_projection():
    common = pytest.importorskip("innon.datasets.common")
    rng = np.random.default_rng(0)
    head = np.tile(np.eye(4), (3, 1, 1))
    head[:, :3, 3] = rng.normal(size=(3, 3))
    pts_H = np.concatenate([rng.uniform(0.3, 0.6, (3, 2, 6, 1)), rng.uniform(-0.15, 0.15, (3, 2, 6, 2))], -1)
    pts_W = pts_H + head[:, None, None, :3, 3]
    kp = common.project_keypoints(head, pts_W, np.ones((3, 2, 6), bool), HEAD_CAMERA.dataset_camera())
    ours = HEAD_CAMERA.project(pts_H) - 0.5
    assert np.allclose(kp.reshape(3, 2, 6, 2), ours, atol=1e-4, equal_nan=True)
