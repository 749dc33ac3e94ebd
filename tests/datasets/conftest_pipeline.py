"""Tiny unified datasets written with the real LeRobot v3 writer, for the pipeline tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from innon.datasets.lerobot import HEAD_IMAGE, EpisodeData, LeRobotWriter
from innon.space import layout

H, W = 240, 320


def frame_image(ep_code: int, t: int) -> np.ndarray:
    """A smooth image whose overall level identifies (episode, frame): compresses well, decodes close."""
    yy, xx = np.mgrid[0:H, 0:W]
    level = (40 + 12 * t + 30 * ep_code) % 200
    img = np.stack([level + xx * 0.1, level + yy * 0.1, np.full_like(xx, level, dtype=float)], -1)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_episode(
    ep_code: int, T: int, embodiment: str, task: str, gripper_robot: bool = False
) -> EpisodeData:
    """state[t] = 100·code + t in every valid slot, action[t] = state[t] + 0.5."""
    state = (
        np.full((T, layout.DIM), 0.0, np.float32) + (100 * ep_code + np.arange(T, dtype=np.float32))[:, None]
    )
    state += np.linspace(0, 0.01, layout.DIM, dtype=np.float32)[None]  # different per dim
    mask = np.ones((T, layout.DIM), bool)
    if gripper_robot:
        for side in layout.SIDES:
            mask[:, layout.FINGERTIPS[side]] = False
    state[~mask] = np.nan  # invalid slots may hold anything; the pipeline must not look at them
    action = state + 0.5
    kp = np.full((T, 24), np.nan, np.float32)
    images = {HEAD_IMAGE: np.stack([frame_image(ep_code, t) for t in range(T)])}
    return EpisodeData(
        state=state,
        state_mask=mask,
        action=action,
        action_mask=mask.copy(),
        keypoints_2d=kp,
        timestamps=np.arange(T) / 30.0,
        images=images,
        task=task,
        embodiment=embodiment,
        source="test",
        original_file=f"ep{ep_code}.hdf5",
    )


# (code, length, embodiment, task, gripper robot)
HUMAN_EPISODES = ((0, 12, "human", "pick up the cup", False), (1, 5, "human", "wipe the table", False))
ROBOT_EPISODES = ((2, 9, "g1_inspire", "pick up the cup", True),)


def write_dataset(root: Path, episodes) -> Path:
    with LeRobotWriter(root, fps=30) as w:
        for code, T, emb, task, grip in episodes:
            w.add_episode(make_episode(code, T, emb, task, grip))
    return root
