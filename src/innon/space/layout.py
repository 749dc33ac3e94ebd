"""The 59-d human-centric state-action layout (v1), as named slices.

Every other module indexes vectors through this file; see docs/SPACE.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SIDES = ("left", "right")
FINGERS = ("thumb", "index", "middle", "ring", "little")
DIM = 59
VERSION = 1


@dataclass(frozen=True)
class Slot:
    name: str
    start: int
    stop: int
    frame: str
    unit: str
    description: str

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)

    @property
    def size(self) -> int:
        return self.stop - self.start


SLOTS: tuple[Slot, ...] = (
    Slot("head_position", 0, 3, "W", "m", "head (egocentric camera) position"),
    Slot("head_rotation_6d", 3, 9, "W", "1", "head rotation, first two columns of R"),
    Slot("left_wrist_position", 9, 12, "H", "m", "left wrist position relative to the head"),
    Slot("left_wrist_rotation_6d", 12, 18, "H", "1", "left wrist rotation relative to the head, 6D"),
    Slot("right_wrist_position", 18, 21, "H", "m", "right wrist position relative to the head"),
    Slot("right_wrist_rotation_6d", 21, 27, "H", "1", "right wrist rotation relative to the head, 6D"),
    Slot(
        "left_fingertips", 27, 42, "left wrist", "m", "thumb, index, middle, ring, little tips (x,y,z each)"
    ),
    Slot(
        "right_fingertips", 42, 57, "right wrist", "m", "thumb, index, middle, ring, little tips (x,y,z each)"
    ),
    Slot("left_gripper", 57, 58, "-", "m", "left thumb-index tip distance"),
    Slot("right_gripper", 58, 59, "-", "m", "right thumb-index tip distance"),
)
SLOT = {s.name: s for s in SLOTS}

# Groups: the units that become valid or invalid together.
HEAD = slice(0, 9)
HEAD_POSITION = SLOT["head_position"].slice
HEAD_ROTATION = SLOT["head_rotation_6d"].slice
WRIST = {"left": slice(9, 18), "right": slice(18, 27)}
WRIST_POSITION = {s: SLOT[f"{s}_wrist_position"].slice for s in SIDES}
WRIST_ROTATION = {s: SLOT[f"{s}_wrist_rotation_6d"].slice for s in SIDES}
FINGERTIPS = {s: SLOT[f"{s}_fingertips"].slice for s in SIDES}
GRIPPER = {s: SLOT[f"{s}_gripper"].start for s in SIDES}
# Pose block of the vector (head + both wrists) and the hand blocks, for code that treats them apart.
POSES = slice(0, 27)


def fingertip_slice(side: str, finger: str) -> slice:
    start = FINGERTIPS[side].start + 3 * FINGERS.index(finger)
    return slice(start, start + 3)


def side_indices(side: str) -> np.ndarray:
    """All vector indices that belong to one hand (wrist pose, fingertips, gripper)."""
    idx = list(range(WRIST[side].start, WRIST[side].stop))
    idx += list(range(FINGERTIPS[side].start, FINGERTIPS[side].stop))
    idx.append(GRIPPER[side])
    return np.array(idx)


def describe() -> list[dict]:
    """The layout table: one row per slot."""
    return [
        {
            "name": s.name,
            "start": s.start,
            "stop": s.stop,
            "frame": s.frame,
            "unit": s.unit,
            "description": s.description,
        }
        for s in SLOTS
    ]


def _check() -> None:
    pos = 0
    for s in SLOTS:
        assert s.start == pos, s
        pos = s.stop
    assert pos == DIM


_check()
