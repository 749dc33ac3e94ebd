"""The structured form of the space and its exact conversion to and from the flat 59-d form.

Structured (all batched over T frames; numpy arrays or torch tensors):
    head        (T, 4, 4)     head pose in the episode world W
    wrists      (T, 2, 4, 4)  left/right canonical wrist poses in the head frame H
    fingertips  (T, 2, 5, 3)  thumb..little tips, each in its own wrist frame
    gripper     (T, 2)        thumb-index distance per hand
    mask        (T, 59)       validity of every slot of the flat vector
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _backend as B
from . import layout as L
from .errors import SpaceError
from .frames import (
    INDEX_MCP,
    LITTLE_MCP,
    MIDDLE_MCP,
    TIPS,
    WRIST,
    episode_world_frame,
    gripper_distance,
    wrist_frame_from_landmarks,
)
from .rotations import check_rotation, matrix_to_rot6d, rot6d_to_matrix
from .se3 import inverse, inverse_transform_points, pose_from_parts, transform_points

FIELD_SHAPES = {
    "head": (4, 4),
    "wrists": (2, 4, 4),
    "fingertips": (2, 5, 3),
    "gripper": (2,),
    "mask": (L.DIM,),
}


def mask_from_parts(head_valid, wrist_valid, tip_valid, gripper_valid):
    """Per-part validity -> (T, 59) slot mask. Shapes (T,), (T, 2), (T, 2, 5), (T, 2)."""
    parts = [B.repeat(head_valid[..., None], 9)]
    parts += [B.repeat(wrist_valid[..., i : i + 1], 9) for i in range(2)]
    parts += [B.repeat(tip_valid[..., i, :], 3) for i in range(2)]
    parts += [gripper_valid]
    return B.cat(parts, axis=-1)


def _check_shape(name: str, x, T: int | None, where: str) -> int:
    want = FIELD_SHAPES[name]
    if x.ndim != len(want) + 1 or tuple(x.shape[1:]) != want:
        raise SpaceError(
            name, f"expected shape (T, {', '.join(map(str, want))}), got {tuple(x.shape)}", where
        )
    if T is not None and x.shape[0] != T:
        raise SpaceError(name, f"has {x.shape[0]} frames but head has {T}", where)
    return x.shape[0]


def _check_finite(name: str, x, valid, where: str) -> None:
    bad = ~B.isfinite(x) & valid
    if bool(bad.any()):
        bad_np = bad.detach().cpu().numpy() if B.is_torch(bad) else bad
        idx = tuple(int(i) for i in np.argwhere(bad_np)[0])
        raise SpaceError(name, f"non-finite value at index {idx} in a slot marked valid", where)


@dataclass(frozen=True)
class HumanCentricState:
    head: Any
    wrists: Any
    fingertips: Any
    gripper: Any
    mask: Any

    def __len__(self) -> int:
        return int(self.head.shape[0])

    # -- per-part views of the mask ------------------------------------------------------------
    def head_valid(self):
        return self.mask[:, L.HEAD].all(-1)

    def wrist_valid(self):
        return B.stack([self.mask[:, L.WRIST[s]].all(-1) for s in L.SIDES], axis=-1)

    def tip_valid(self):
        sl = [self.mask[:, L.FINGERTIPS[s]].reshape(-1, 5, 3).all(-1) for s in L.SIDES]
        return B.stack(sl, axis=1)

    def validate(self, where: str = "", check_rotations: bool = True) -> HumanCentricState:
        T = _check_shape("head", self.head, None, where)
        for name in ("wrists", "fingertips", "gripper", "mask"):
            _check_shape(name, getattr(self, name), T, where)
        hv, wv, tv = self.head_valid(), self.wrist_valid(), self.tip_valid()
        _check_finite("head", self.head, hv[:, None, None], where)
        _check_finite("wrists", self.wrists, wv[:, :, None, None], where)
        _check_finite("fingertips", self.fingertips, tv[..., None], where)
        gv = self.mask[:, [L.GRIPPER[s] for s in L.SIDES]]
        _check_finite("gripper", self.gripper, gv, where)
        if check_rotations:
            check_rotation(self.head[:, :3, :3], "head", hv, where=where)
            for i, s in enumerate(L.SIDES):
                check_rotation(self.wrists[:, i, :3, :3], f"{s}_wrist", wv[:, i], where=where)
        return self

    # -- flat form --------------------------------------------------------------------------------
    def to_flat(self, validate: bool = True, where: str = ""):
        """-> (vector (T, 59), mask (T, 59)); invalid slots hold 0."""
        if validate:
            self.validate(where)
        h, w, f = self.head, self.wrists, self.fingertips
        T = len(self)
        parts = [h[:, :3, 3], matrix_to_rot6d(h[:, :3, :3])]
        for i in range(2):
            parts += [w[:, i, :3, 3], matrix_to_rot6d(w[:, i, :3, :3])]
        parts += [f[:, 0].reshape(T, 15), f[:, 1].reshape(T, 15), self.gripper]
        vec = B.cat(parts, axis=-1)
        return B.where(self.mask, vec, B.zeros(vec, vec.shape)), self.mask

    @classmethod
    def from_flat(cls, vec, mask=None, where: str = "") -> HumanCentricState:
        """Decode (T, 59) vectors; 6D rotations by Gram-Schmidt; invalid slots become identity/0."""
        if vec.ndim != 2 or vec.shape[1] != L.DIM:
            raise SpaceError("state", f"expected shape (T, {L.DIM}), got {tuple(vec.shape)}", where)
        if mask is None:
            mask = B.isfinite(vec)
        if tuple(mask.shape) != tuple(vec.shape):
            raise SpaceError(
                "mask", f"shape {tuple(mask.shape)} differs from the vector's {tuple(vec.shape)}", where
            )
        for s in L.SLOTS:
            _check_finite(s.name, vec[:, s.slice], mask[:, s.slice], where)
        # Zero the invalid slots before decoding: no NaN may reach a valid output or a gradient.
        vec = B.where(mask, vec, B.zeros(vec, vec.shape))
        T = vec.shape[0]
        ident6 = B.asarray_like([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], vec)

        def pose(pos_sl, rot_sl):
            d6 = vec[:, rot_sl]
            ok = mask[:, rot_sl].all(-1)[:, None]
            R = rot6d_to_matrix(B.where(ok, d6, ident6 + 0 * d6))
            return pose_from_parts(R, vec[:, pos_sl])

        head = pose(L.HEAD_POSITION, L.HEAD_ROTATION)
        wrists = B.stack([pose(L.WRIST_POSITION[s], L.WRIST_ROTATION[s]) for s in L.SIDES], axis=1)
        tips = B.stack([vec[:, L.FINGERTIPS[s]].reshape(T, 5, 3) for s in L.SIDES], axis=1)
        gripper = vec[:, [L.GRIPPER[s] for s in L.SIDES]]
        return cls(head, wrists, tips, gripper, mask)

    # -- back to the world --------------------------------------------------------------------------
    def wrists_in_world(self):
        return self.head[:, None] @ self.wrists

    def fingertips_in_world(self):
        return transform_points(self.wrists_in_world(), self.fingertips)


def _sanitize_poses(T, valid):
    eye = B.eye_like(T, 4, T.shape[:-2])
    return B.where(valid[..., None, None], T, eye)


def state_from_world(head_W, wrists_W, tips_W, head_valid=None, wrist_valid=None, tip_valid=None):
    """Structured state from world-frame quantities (numpy or torch; NaN marks invalid).

    head_W (T,4,4), wrists_W (T,2,4,4) canonical wrist poses, tips_W (T,2,5,3).
    Wrist-in-head needs head and wrist; tips-in-wrist need the wrist and the tip; the
    gripper distance needs the thumb and index tips.
    """
    fin_h = B.isfinite(head_W).all(-1).all(-1)
    fin_w = B.isfinite(wrists_W).all(-1).all(-1)
    fin_t = B.isfinite(tips_W).all(-1)
    hv = fin_h if head_valid is None else fin_h & head_valid
    wv = fin_w if wrist_valid is None else fin_w & wrist_valid
    tv = fin_t if tip_valid is None else fin_t & tip_valid
    head = _sanitize_poses(head_W, hv)
    wrists_w = _sanitize_poses(wrists_W, wv)
    tips_w = B.where(tv[..., None], tips_W, B.zeros(tips_W, tips_W.shape))
    wrists = inverse(head)[:, None] @ wrists_w
    tips = inverse_transform_points(wrists_w, tips_w)
    wv_h = wv & hv[:, None]
    tv = tv & wv[..., None]
    gv = tv[..., 0] & tv[..., 1]
    gripper = B.where(gv, gripper_distance(tips), B.zeros(tips, gv.shape))
    tips = B.where(tv[..., None], tips, B.zeros(tips, tips.shape))
    wrists = _sanitize_poses(wrists, wv_h)
    return HumanCentricState(head, wrists, tips, gripper, mask_from_parts(hv, wv_h, tv, gv))


def state_from_landmarks(head_W, landmarks_W, landmark_valid=None, head_valid=None, min_palm: float = 1e-4):
    """Structured state from the head pose and per-hand landmarks, all in W.

    landmarks_W (T, 2, 9, 3) in the order of `frames.LANDMARKS` (wrist, index/middle/little
    MCP, five tips); landmark_valid (T, 2, 9) optional. A hand whose palm landmarks are
    missing or degenerate (collinear) gets an invalid wrist, hence invalid tips.
    """
    lm = landmarks_W
    fin = B.isfinite(lm).all(-1)
    lv = fin if landmark_valid is None else fin & landmark_valid
    lm = B.where(lv[..., None], lm, B.zeros(lm, lm.shape))
    palm_ok = lv[..., WRIST] & lv[..., INDEX_MCP] & lv[..., MIDDLE_MCP] & lv[..., LITTLE_MCP]
    # degenerate palms: too short a wrist->middle segment or collinear MCPs
    seg = B.norm(lm[..., MIDDLE_MCP, :] - lm[..., WRIST, :], keepdims=False)
    across = B.norm(lm[..., INDEX_MCP, :] - lm[..., LITTLE_MCP, :], keepdims=False)
    palm_ok = palm_ok & (seg > min_palm) & (across > min_palm)
    # substitute a well-formed dummy palm where invalid so no NaN is produced
    dummy = B.asarray_like([[0, 0, 0], [0.1, 0.02, 0], [0.1, 0, 0], [0.1, -0.04, 0]], lm)
    palm = B.where(palm_ok[..., None, None], lm[..., :4, :], dummy + 0 * lm[..., :4, :])
    sides = [
        wrist_frame_from_landmarks(palm[:, i, 0], palm[:, i, 1], palm[:, i, 2], palm[:, i, 3], s)
        for i, s in enumerate(L.SIDES)
    ]
    wrists_W = B.stack(sides, axis=1)
    tips_W = lm[..., TIPS, :]
    return state_from_world(head_W, wrists_W, tips_W, head_valid, palm_ok, lv[..., TIPS])


def to_episode_world(head_src, landmarks_src=None, poses_src=(), head_valid=None):
    """Move a whole episode from a gravity-aligned z-up source frame into its world W.

    Returns (T_W_from_src, head_W, landmarks_W or None, [poses_W]).
    """
    T = episode_world_frame(head_src, head_valid)
    head = T @ np.asarray(head_src, dtype=np.float64)
    lm = None
    if landmarks_src is not None:
        lm_src = np.asarray(landmarks_src, dtype=np.float64)
        lm = lm_src @ T[:3, :3].T + T[:3, 3]
    return T, head, lm, [T @ np.asarray(p, dtype=np.float64) for p in poses_src]
