"""Writes a small mixed human + robot unified dataset on disk (real LeRobot v3 files, real videos)."""

from __future__ import annotations

import numpy as np

from innon.datasets.lerobot import HEAD_IMAGE, KEYPOINT_DIM, EpisodeData, LeRobotWriter
from innon.space.example import example_sequence


def make_episode(k: int, embodiment: str, frames: int = 16) -> EpisodeData:
    """A variation of the built-in human sequence; robot episodes look different (tint, offset)."""
    vec, mask = example_sequence(frames + 1, seed=k).to_flat()
    vec = vec.astype(np.float32)
    robot = embodiment != "human"
    if robot:
        vec = vec + 0.02
    img = np.zeros((frames, 240, 320, 3), np.uint8)
    img[..., 0 if robot else 2] = 160
    img[:, 100:140, 40 + 10 * k : 100 + 10 * k] = 255
    return EpisodeData(
        state=vec[:-1],
        state_mask=mask[:-1],
        action=vec[1:],
        action_mask=mask[1:],
        keypoints_2d=np.full((frames, KEYPOINT_DIM), np.nan, np.float32),
        timestamps=np.arange(frames) / 30.0,
        images={HEAD_IMAGE: img},
        task="pick up the cube" if k % 2 else "wave hello",
        embodiment=embodiment,
        source="test",
    )


def write_mixed(root, n_human: int = 3, n_robot: int = 3, frames: int = 16):
    with LeRobotWriter(root) as w:
        for k in range(n_human):
            w.add_episode(make_episode(k, "human", frames))
        for k in range(n_robot):
            w.add_episode(make_episode(k, "innon_humanoid", frames))
    return root
