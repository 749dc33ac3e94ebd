import numpy as np
import torch

from innon.space import ARKIT_CAMERA_TO_HEAD, arkit_to_zup, episode_world_frame, wrist_frame_from_landmarks
from innon.space.example import hand_landmarks
from innon.space.se3 import make_pose


def test_arkit_camera_looking_forward_becomes_head_x_forward_z_up():
    # ARKit: y up; a camera at 1.5 m looking along ARKit -z (its own -z), y up, x right
    cam = make_pose(np.eye(3), np.array([0.3, 1.5, -2.0]))
    head = arkit_to_zup(cam) @ ARKIT_CAMERA_TO_HEAD
    R = head[:3, :3]
    np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-12)  # head up = world up
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-12)  # looks along world +x (= ARKit -z)
    np.testing.assert_allclose(head[2, 3], 1.5)  # ARKit height becomes z
    assert np.isclose(np.linalg.det(R), 1)


def test_episode_world_puts_first_head_at_origin_facing_x():
    yaw = 1.1
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    pitch = np.array([[np.cos(0.5), 0, np.sin(0.5)], [0, 1, 0], [-np.sin(0.5), 0, np.cos(0.5)]])
    head = make_pose(R @ pitch, np.array([1.0, -2.0, 1.6]))[None]
    T = episode_world_frame(head)
    h = T @ head[0]
    np.testing.assert_allclose(h[:3, 3], 0, atol=1e-12)
    np.testing.assert_allclose(h[:3, :3], pitch, atol=1e-12)  # only the yaw is removed


def test_episode_world_handles_head_looking_straight_down():
    down = np.array([[0, 0, 1.0], [0, 1, 0], [-1.0, 0, 0]])  # x (forward) = -z, z (up) = +x
    T = episode_world_frame(make_pose(down, np.zeros(3))[None])
    np.testing.assert_allclose((T[:3, :3] @ down)[:, 2], [1, 0, 0], atol=1e-12)


def test_wrist_frame_from_landmarks_right_and_left_palm_down():
    for side in ("left", "right"):
        lm = hand_landmarks(np.zeros(1), side)[0]  # canonical frame = identity by construction
        T = wrist_frame_from_landmarks(lm[0], lm[1], lm[2], lm[3], side)
        np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)
        # curled fingers go toward +z: the side the fingers close towards
        curled = hand_landmarks(np.ones(1), side)[0]
        assert (curled[5:, 2] > 0.02).all()
    # torch path agrees
    lm = torch.tensor(hand_landmarks(np.zeros(1), "right"))
    T = wrist_frame_from_landmarks(lm[:, 0], lm[:, 1], lm[:, 2], lm[:, 3], "right")
    np.testing.assert_allclose(T[0, :3, :3].numpy(), np.eye(3), atol=1e-12)
