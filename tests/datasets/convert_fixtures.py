"""Format-faithful source files written from a known ground truth, for the converter tests.

Each writer takes the ground-truth tracking (innon.space.example.example_tracking: head poses and
landmarks in a z-up source world) and writes it in the source's own conventions (ARKit y-up,
Y2Z / hand2inspire, 6D rows, ...), with a tiny real mp4 whose frame k is recognisable by its
brightness, so the tests can check that the converter picked the right image for each frame.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from innon.datasets.video import encode_video
from innon.space import ARKIT_CAMERA_TO_HEAD, ARKIT_TO_ZUP, state_from_landmarks, to_episode_world
from innon.space.example import example_tracking

EGODEX_JOINTS = {
    "Hand": 0,
    "IndexFingerKnuckle": 1,
    "MiddleFingerKnuckle": 2,
    "LittleFingerKnuckle": 3,
    "ThumbTip": 4,
    "IndexFingerTip": 5,
    "MiddleFingerTip": 6,
    "RingFingerTip": 7,
    "LittleFingerTip": 8,
}


def frame_level(k: int) -> int:
    """Brightness of source frame k (distinct for neighbouring frames, robust to compression)."""
    return 20 + (k * 37) % 200


def level_video(path: Path, n: int, height: int, width: int, fps: float = 30.0) -> np.ndarray:
    """A real mp4 of n frames whose frame k is uniformly `frame_level(k)` with a small gradient."""
    g = np.linspace(0, 10, width, dtype=np.float64)[None, :, None]
    frames = np.stack([np.clip(frame_level(k) + g + np.zeros((height, 1, 3)), 0, 255) for k in range(n)])
    frames = frames.astype(np.uint8)
    encode_video(path, frames, fps=fps)
    return frames


def ground_truth(n: int, seed: int = 0):
    """(tracking, state (n,59), mask (n,59), head_W, landmarks_W) of the example sequence."""
    tr = example_tracking(n, seed=seed)
    _, head_W, lm_W, _ = to_episode_world(tr.head, tr.landmarks)
    st = state_from_landmarks(head_W, lm_W)
    vec, mask = st.to_flat()
    return tr, np.asarray(vec), np.asarray(mask), head_W, lm_W


def write_egodex(
    folder: Path,
    name: str = "0",
    n: int = 12,
    seed: int = 0,
    size: tuple[int, int] = (54, 96),
    which: str = "2",
    llm_type: str = "reversible",
    drop_key: str | None = None,
    video_frames: int | None = None,
    nan_head_at: int | None = None,
) -> dict:
    """An EgoDex episode `<folder>/<name>.hdf5` + `.mp4` (source world z-up -> ARKit y-up)."""
    folder.mkdir(parents=True, exist_ok=True)
    tr = example_tracking(n, seed=seed)
    to_arkit = np.linalg.inv(ARKIT_TO_ZUP)
    cam_zup = tr.head @ np.linalg.inv(ARKIT_CAMERA_TO_HEAD)
    cam = to_arkit @ cam_zup
    if nan_head_at is not None:
        cam[nan_head_at, 0, 3] = np.nan
    h, w = size
    K = np.array([[736.6339, 0, 960], [0, 736.6339, 540], [0, 0, 1.0]])
    K[:2] *= w / 1920.0
    path = folder / f"{name}.hdf5"
    with h5py.File(path, "w") as f:
        f["transforms/camera"] = cam
        f["camera/intrinsic"] = K
        rng = np.random.default_rng(seed)
        for s, side in enumerate(("left", "right")):
            for joint, j in EGODEX_JOINTS.items():
                key = f"{side}{joint}"
                if key == drop_key:
                    continue
                T = np.tile(np.eye(4), (n, 1, 1))
                T[:, :3, 3] = tr.landmarks[:, s, j] @ to_arkit[:3, :3].T
                f[f"transforms/{key}"] = T
                f[f"confidences/{key}"] = rng.uniform(0.8, 1.0, n)
        # A body joint the converter must ignore.
        f["transforms/hip"] = np.tile(np.eye(4), (n, 1, 1))
        f.attrs["llm_description"] = "pick up the red cup"
        f.attrs["llm_description2"] = "put down the red cup"
        f.attrs["which_llm_description"] = which
        f.attrs["llm_type"] = llm_type
        f.attrs["task"] = "cup_pick"
    level_video(folder / f"{name}.mp4", video_frames or n, h, w)
    return {"path": path, "tracking": tr, "K": K, "camera_arkit": cam, "size": size}


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj))
