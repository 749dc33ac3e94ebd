"""What retargeting aims at: the human-centric vector (T, 59) decoded into wrist poses in the robot's
root frame, fingertip targets in the canonical wrist frames and gripper openings, with what is valid.

``source="robot"`` reads the vector as this robot's own (the exact inverse of `Robot.forward`);
``source="human"`` maps human motion onto the robot: the config's ``workspace`` (shoulder to
shoulder in the heading frame of the human head) or ``arm_scale`` for the wrists, per-finger
``scale`` for the fingertips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from innon.space import SIDES, layout, rot6d_to_matrix

from .config import Offset

_ID6 = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])


@dataclass(frozen=True)
class Targets:
    """Per frame and side (left, right): the arrays the solvers take."""

    wrist: np.ndarray  # (T, 2, 4, 4) wrist poses in the root frame
    wrist_valid: np.ndarray  # (T, 2)
    tips: np.ndarray  # (T, 2, 5, 3) m, canonical wrist frame (scaled for human sources)
    tips_valid: np.ndarray  # (T, 2, 5)
    grip: np.ndarray  # (T, 2) gripper opening (m)
    grip_valid: np.ndarray  # (T, 2)

    def __len__(self) -> int:
        return self.wrist.shape[0]

    def take(self, idx) -> Targets:
        """The frames ``idx`` (an index array or slice)."""
        return Targets(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def _rot6d_ok(d6):
    """Rotations with a near-zero 6D column cannot be decoded: (T, 6) -> (T,) bool."""
    return (np.linalg.norm(d6[:, :3], axis=-1) > 1e-6) & (np.linalg.norm(d6[:, 3:], axis=-1) > 1e-6)


def decode(solver, hc, mask, source: str) -> Targets:
    """hc (T, 59) float64, mask (T, 59) bool or None -> `Targets` for ``solver`` (an `ik.Retargeter`).

    Masked, non-finite and undecodable (near-zero 6D column) entries are invalid."""
    T = hc.shape[0]
    mask = np.ones(hc.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).reshape(hc.shape)
    mask = mask & np.isfinite(hc)
    vec = np.where(mask, hc, 0.0)
    for s in SIDES:
        mask[:, layout.WRIST[s]] &= _rot6d_ok(vec[:, layout.WRIST_ROTATION[s]])[:, None]
    vec = np.where(mask, vec, 0.0)
    # decode only what IK needs (wrist poses, fingertips); the head is not a target
    wv = np.stack([mask[:, layout.WRIST[s]].all(-1) for s in SIDES], 1)
    tv = np.stack([mask[:, layout.FINGERTIPS[s]].reshape(T, 5, 3).all(-1) for s in SIDES], 1)
    R = rot6d_to_matrix(
        np.where(wv[..., None], np.stack([vec[:, layout.WRIST_ROTATION[s]] for s in SIDES], 1), _ID6)
    )
    wrists_in_head = np.zeros((T, 2, 4, 4))
    wrists_in_head[..., :3, :3] = R
    wrists_in_head[..., :3, 3] = np.stack([vec[:, layout.WRIST_POSITION[s]] for s in SIDES], 1)
    wrists_in_head[..., 3, 3] = 1.0
    tips = np.stack([vec[:, layout.FINGERTIPS[s]].reshape(T, 5, 3) for s in SIDES], 1)
    if source == "human":
        tips = np.stack([tips[:, i] * solver._scale(s)[:, None] for i, s in enumerate(SIDES)], 1)
    grip = [layout.GRIPPER[s] for s in SIDES]
    return Targets(
        wrist=wrist_targets(solver, vec, mask, wrists_in_head, source),
        wrist_valid=wv,
        tips=tips,
        tips_valid=tv,
        grip=vec[:, grip],
        grip_valid=mask[:, grip],
    )


def wrist_targets(solver, vec, mask, wrists_in_head, source: str) -> np.ndarray:
    """The wrist poses the arms aim at, in the root frame (T, 2, 4, 4).

    A robot's own vector: its head-relative wrists through the head at the nominal posture (the
    exact inverse of `forward`). Human motion with a config ``workspace``: shoulder to shoulder
    (`config.Workspace`) in the heading frame of the human head; without one, head-relative
    with positions scaled by ``arm_scale``.
    """
    rb = solver.robot
    ws = rb.config.workspace
    if source == "robot" or ws is None:
        w = wrists_in_head
        if source == "human" and rb.config.arm_scale != 1.0:
            w = w.copy()
            w[..., :3, 3] *= rb.config.arm_scale
        return solver.head_root[None, None] @ w
    # the human head's rotation in its gravity-aligned world (its position cancels: the wrists are
    # head-relative); where it is missing, the robot's own head tilt stands in
    d6 = vec[:, layout.HEAD_ROTATION]
    hv = mask[:, layout.HEAD_ROTATION].all(-1) & _rot6d_ok(d6)
    R_head = np.where(
        hv[:, None, None], rot6d_to_matrix(np.where(hv[:, None], d6, _ID6)), solver.head_root[:3, :3]
    )
    # heading: the horizontal direction of x + z of the head (x alone degenerates looking down)
    f = R_head[:, :, 0] + R_head[:, :, 2]
    f[:, 2] = 0.0
    n = np.linalg.norm(f, axis=-1, keepdims=True)
    f = np.where(n > 1e-6, f / np.maximum(n, 1e-12), [1.0, 0.0, 0.0])
    up = np.broadcast_to([0.0, 0.0, 1.0], f.shape)
    R_heading = np.stack([f, np.cross(up, f), up], -1)  # columns: forward, left, up
    R = np.swapaxes(R_heading, -1, -2) @ R_head  # head axes in the heading frame
    out = np.zeros_like(wrists_in_head)
    out[..., 3, 3] = 1.0
    for i, s in enumerate(SIDES):
        arm = solver.arm[s]
        mirror = np.array([1.0, 1.0 if s == "left" else -1.0, 1.0])
        k = ws.scale or ws.reach * arm.reach / ws.human_arm
        d = (R @ wrists_in_head[:, i, :3, 3, None])[..., 0] - np.array(ws.human_shoulder) * mirror
        out[:, i, :3, 3] = arm.origin + k * d + np.asarray(ws.offset) * mirror
        # mirrored through the x-z plane, a rotation (roll, pitch, yaw) becomes (-roll, pitch, -yaw)
        rot = Offset(rpy=tuple(np.array(ws.rotation) * mirror[[1, 0, 1]])).matrix()[:3, :3]
        out[:, i, :3, :3] = R @ wrists_in_head[:, i, :3, :3] @ rot
    return out
