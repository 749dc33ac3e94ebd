"""The demo's mixed human + robot dataset, rendered in MuJoCo on the built-in embodiment.

Human episodes: variations of the built-in tracking (``innon.space.example.example_tracking`` with
other seeds), turned into the human-centric space and drawn as hands in the tabletop scene from
the head camera. Robot episodes: the same kind of motion retargeted to ``innon_humanoid`` (IK),
replayed in MuJoCo with the same table (images from the robot's head camera), and brought back
into the space by forward kinematics (so state and action are the robot's own, as for real
robot logs). Both are written with the LeRobot writer (unified layout, per-embodiment stats).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROBOT = "innon_humanoid"
TASKS = ("reach for the red cube", "reach for the green can")


@dataclass(frozen=True)
class DemoDataConfig:
    human_episodes: int = 8
    robot_episodes: int = 8
    frames: int = 30  # per episode, at 30 Hz
    seed: int = 0


def _keypoints(head_W: np.ndarray, lm_W: np.ndarray) -> np.ndarray:
    """Wrist + fingertip pixels in the head image (NaN where not visible)."""
    from innon.datasets.common import project_keypoints
    from innon.datasets.lerobot import KEYPOINT_DIM
    from innon.sim.camera import HEAD_CAMERA

    try:
        from innon.datasets.common import KEYPOINT_LANDMARKS
    except ImportError:  # older pipeline: no keypoints
        return np.full((len(head_W), KEYPOINT_DIM), np.nan, np.float32)
    pts = lm_W[:, :, KEYPOINT_LANDMARKS]
    return project_keypoints(head_W, pts, np.isfinite(pts).all(-1), HEAD_CAMERA.dataset_camera())


def human_episode(k: int, frames: int, scene):
    """One rendered human episode (seed k of the built-in tracking)."""
    from innon.datasets.lerobot import HEAD_IMAGE, EpisodeData
    from innon.sim.tabletop import render_human
    from innon.space import state_from_landmarks, to_episode_world
    from innon.space.example import example_tracking

    tr = example_tracking(frames + 1, seed=1000 + k)
    _, head_W, lm_W, _ = to_episode_world(tr.head, tr.landmarks)
    vec, mask = state_from_landmarks(head_W, lm_W).to_flat()
    images = render_human(scene, head_W[:frames], lm_W[:frames])
    return EpisodeData(
        state=np.asarray(vec[:-1], np.float32),
        state_mask=np.asarray(mask[:-1], bool),
        action=np.asarray(vec[1:], np.float32),
        action_mask=np.asarray(mask[1:], bool),
        keypoints_2d=_keypoints(head_W[:frames], lm_W[:frames]),
        timestamps=np.arange(frames) / 30.0,
        images={HEAD_IMAGE: images},
        task=TASKS[k % len(TASKS)],
        embodiment="human",
        source="demo_sim_human",
        original_file=f"example_tracking(seed={1000 + k})",
    )


def robot_episode(k: int, frames: int, robot, sim):
    """One robot episode: a tracking variation retargeted to the robot, replayed and rendered, with
    state/action from forward kinematics of the joint trajectory (action[t] = FK(q[t+1]))."""
    from innon.datasets.lerobot import HEAD_IMAGE, KEYPOINT_DIM, EpisodeData
    from innon.space.example import example_sequence

    vec, mask = example_sequence(frames + 1, seed=2000 + k).to_flat()
    q = robot.inverse(np.asarray(vec, np.float64), np.asarray(mask, bool), source="human")
    hc, hmask = robot.forward(q, episode_world=True)
    images, _ = sim.play(q[:frames])
    return EpisodeData(
        state=np.asarray(hc[:-1], np.float32),
        state_mask=np.asarray(hmask[:-1], bool),
        action=np.asarray(hc[1:], np.float32),
        action_mask=np.asarray(hmask[1:], bool),
        keypoints_2d=np.full((frames, KEYPOINT_DIM), np.nan, np.float32),
        timestamps=np.arange(frames) / 30.0,
        images={HEAD_IMAGE: images},
        task=TASKS[k % len(TASKS)],
        embodiment=ROBOT,
        source="demo_sim_robot",
        original_file=f"retarget(example_sequence(seed={2000 + k}))",
    ), q


def generate(root: Path, cfg: DemoDataConfig = DemoDataConfig(), progress: bool = True) -> dict:
    """Write the mixed dataset to ``root`` (LeRobot v3); returns counts and timings."""
    from tqdm import tqdm

    from innon.datasets.lerobot import LeRobotWriter
    from innon.robots import load_robot
    from innon.sim.interface import MujocoRobot
    from innon.sim.tabletop import build_human_scene

    root = Path(root)
    t0 = time.perf_counter()
    robot = load_robot(ROBOT)
    scene = build_human_scene()
    sim = MujocoRobot(robot)
    n = cfg.human_episodes + cfg.robot_episodes
    bar = tqdm(total=n, desc="demo data (render)", unit="episode", disable=not progress)
    try:
        with LeRobotWriter(root) as w:
            # alternate so that an interrupted run still holds both embodiments
            for k in range(max(cfg.human_episodes, cfg.robot_episodes)):
                if k < cfg.human_episodes:
                    w.add_episode(human_episode(cfg.seed + k, cfg.frames, scene))
                    bar.update(1)
                if k < cfg.robot_episodes:
                    ep, _ = robot_episode(cfg.seed + k, cfg.frames, robot, sim)
                    w.add_episode(ep)
                    bar.update(1)
    finally:
        bar.close()
        sim.close()
    return {
        "root": str(root),
        "episodes": n,
        "frames": n * cfg.frames,
        "seconds": time.perf_counter() - t0,
    }
