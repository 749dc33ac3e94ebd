"""A built-in, recorded-style human sequence: tracking in an arbitrary z-up world.

Used by the demo, tests and benchmarks wherever a plausible human motion is needed without
external data: a head that looks down at a table and turns a little, two hands that reach,
close their fingers (a grasp) and open again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import so3_exp, yaw_rotation
from .se3 import make_pose, transform_points
from .state import HumanCentricState, state_from_landmarks, to_episode_world

# Right-hand landmarks in the canonical wrist frame (x to the middle MCP, z out of the palm,
# y toward the little finger for the right hand); the left hand mirrors y.
_MCP = np.array([[0.085, -0.022, 0.0], [0.090, 0.0, 0.0], [0.075, 0.038, 0.0]])  # index, middle, little
_FINGER_ROOT = np.array([[0.085, -0.022, 0.0], [0.090, 0.0, 0.0], [0.084, 0.019, 0.0], [0.075, 0.038, 0.0]])
_FINGER_LEN = np.array([0.075, 0.082, 0.076, 0.062])
_THUMB_ROOT = np.array([0.025, -0.030, 0.010])
_THUMB_LEN = 0.065


def hand_landmarks(curl: np.ndarray, side: str) -> np.ndarray:
    """(T,) finger curl in [0, 1] -> landmarks (T, 9, 3) in the canonical wrist frame."""
    curl = np.asarray(curl, dtype=np.float64)
    T = curl.shape[0]
    ang = curl[:, None] * 1.6  # radians of total flexion toward the palm side (+z)
    tips = _FINGER_ROOT[None] + _FINGER_LEN[None, :, None] * np.stack(
        [np.cos(ang), np.zeros_like(ang), np.sin(ang)], axis=-1
    ) * np.array([1.0, 1.0, 1.0])
    # the thumb swings from abducted toward the index tip as the hand closes
    th_open = np.array([0.055, -0.075, 0.02])
    th_dir_closed = (tips[:, 0] - _THUMB_ROOT) / np.linalg.norm(
        tips[:, 0] - _THUMB_ROOT, axis=-1, keepdims=True
    )
    th_dir_open = th_open / np.linalg.norm(th_open)
    th_dir = (1 - curl[:, None]) * th_dir_open + curl[:, None] * th_dir_closed
    th_dir /= np.linalg.norm(th_dir, axis=-1, keepdims=True)
    thumb_tip = _THUMB_ROOT + _THUMB_LEN * (0.7 + 0.3 * (1 - curl[:, None])) * th_dir
    lm = np.concatenate(
        [np.zeros((T, 1, 3)), np.broadcast_to(_MCP, (T, 3, 3)), thumb_tip[:, None], tips], axis=1
    )
    if side == "left":
        lm = lm * np.array([1.0, -1.0, 1.0])
    return lm


@dataclass(frozen=True)
class ExampleTracking:
    """Raw tracking of the example in its source world (z up, arbitrary origin and yaw)."""

    timestamps: np.ndarray  # (T,)
    head: np.ndarray  # (T, 4, 4) head pose (x forward, y left, z up)
    landmarks: np.ndarray  # (T, 2, 9, 3), frames.LANDMARKS order
    wrists: np.ndarray  # (T, 2, 4, 4) the canonical wrist poses used to place the landmarks
    curl: np.ndarray  # (T, 2)


def example_tracking(num_frames: int = 90, rate: float = 30.0, seed: int = 0) -> ExampleTracking:
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / rate
    phase = 2 * np.pi * t / max(t[-1], 1e-6)
    # arbitrary source-world placement, as a recording would have
    src_yaw = rng.uniform(-np.pi, np.pi)
    src_origin = rng.uniform(-2, 2, size=3) * np.array([1, 1, 0]) + np.array([0, 0, 0.0])
    # head: 1.6 m, pitched down ~35 deg, small yaw sweep and sway
    yaw = 0.25 * np.sin(phase) + rng.uniform(-0.1, 0.1)
    pitch = np.deg2rad(35 + 5 * np.sin(2 * phase))
    R_head = yaw_rotation(src_yaw + yaw) @ so3_exp(np.stack([np.zeros_like(t), pitch, np.zeros_like(t)], -1))
    p_head = src_origin + np.stack(
        [0.03 * np.sin(phase), 0.02 * np.sin(2 * phase), 1.6 + 0.01 * np.cos(phase)], -1
    )
    p_head = p_head @ yaw_rotation(src_yaw).T * np.array([1, 1, 1])
    head = make_pose(R_head, p_head)
    # wrists: in front of the body, reach forward and back; palms down, turned inward
    body = make_pose(yaw_rotation(np.full_like(t, src_yaw)), p_head * np.array([1, 1, 0]))
    reach = 0.5 - 0.5 * np.cos(phase)
    wrists, lms, curls = [], [], []
    for k, side in enumerate(("left", "right")):
        sgn = 1.0 if side == "left" else -1.0
        pos = np.stack(
            [0.30 + 0.15 * reach, sgn * (0.20 - 0.05 * reach), 0.95 + 0.05 * np.sin(phase + k)], -1
        )
        roll = sgn * np.deg2rad(20) * np.ones_like(t)
        Rw = so3_exp(np.stack([np.pi + roll, np.zeros_like(t), sgn * -0.3 * np.ones_like(t)], -1))
        Tw = body @ make_pose(Rw, pos)
        curl = np.clip(1.2 * np.sin(phase / 2) ** 2 - 0.1, 0, 1) * (0.9 + 0.1 * k)
        lm_local = hand_landmarks(curl, side)
        lms.append(transform_points(Tw, lm_local))
        wrists.append(Tw)
        curls.append(curl)
    return ExampleTracking(
        timestamps=t,
        head=head,
        landmarks=np.stack(lms, axis=1),
        wrists=np.stack(wrists, axis=1),
        curl=np.stack(curls, axis=1),
    )


def example_sequence(num_frames: int = 90, rate: float = 30.0, seed: int = 0) -> HumanCentricState:
    """The example tracking normalised into its episode world and the human-centric space."""
    tr = example_tracking(num_frames, rate, seed)
    _, head_W, lm_W, _ = to_episode_world(tr.head, tr.landmarks)
    return state_from_landmarks(head_W, lm_W)
