"""Format-faithful source files written from a known ground truth, for the converter tests.

Each writer takes the ground-truth tracking (innon.space.example.example_tracking: head poses and
landmarks in a z-up source world) and writes it in the source's own conventions (ARKit y-up,
Y2Z / hand2inspire, 6D rows, ...), with a tiny real mp4 whose frame k is recognisable by its
brightness, so the tests can check that the converter picked the right image for each frame.
"""

from __future__ import annotations

import json
from datetime import UTC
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


# ---------------------------------------------------------------------------------------------- PH2D
INSPIRE_TO_CANONICAL = np.array([[0, 0, 1], [0, -1, 0], [1, 0, 0]], dtype=np.float64)


def canonical_world(tr):
    """Ground-truth canonical wrist poses (T,2,4,4) in the source world, from the landmarks."""
    from innon.space import wrist_frame_from_landmarks

    lm = tr.landmarks
    return np.stack(
        [
            wrist_frame_from_landmarks(lm[:, s, 0], lm[:, s, 1], lm[:, s, 2], lm[:, s, 3], side)
            for s, side in enumerate(("left", "right"))
        ],
        axis=1,
    )


def ph2d_vectors(tr) -> np.ndarray:
    """The 128-d processed PH2D vectors of a tracking (source world z-up), HAT conventions."""
    from innon.space import matrix_to_rot6d_rows

    n = tr.head.shape[0]
    v = np.zeros((n, 128), np.float32)
    R_head = tr.head[:, :3, :3]
    v[:, 3:9] = matrix_to_rot6d_rows(R_head)  # head xyz stays zero
    Wc = canonical_world(tr)
    for s, side in enumerate(("left", "right")):
        R_stored = (
            Wc[:, s, :3, :3] @ INSPIRE_TO_CANONICAL.T
        )  # wrist frame in Inspire base axes, world orientation
        p_rel = Wc[:, s, :3, 3] - tr.head[:, :3, 3]  # head-relative translation, world axes
        tips = tr.landmarks[:, s, 4:9] - Wc[:, s, None, :3, 3]
        tips_insp = np.einsum("tji,tkj->tki", R_stored, tips)  # R_stored^T (p - p_wrist)
        pos, rot, pts = {"left": (80, 83, 10), "right": (30, 33, 40)}[side]
        v[:, pos : pos + 3] = p_rel
        v[:, rot : rot + 6] = matrix_to_rot6d_rows(R_stored)
        v[:, pts + 3 : pts + 18] = tips_insp.reshape(n, 15)  # point 0 (wrist) stays zero
    return v


def jpeg_rows(frames: np.ndarray) -> np.ndarray:
    """JPEG (quality 50) bytes per frame as zero-padded uint8 rows, as PH2D stores images."""
    import io

    from PIL import Image

    blobs = []
    for f in frames:
        b = io.BytesIO()
        Image.fromarray(f).save(b, format="JPEG", quality=50)
        blobs.append(np.frombuffer(b.getvalue(), np.uint8))
    rows = np.zeros((len(blobs), max(len(b) for b in blobs) + 7), np.uint8)
    for i, b in enumerate(blobs):
        rows[i, : len(b)] = b
    return rows


def level_frames(n: int, height: int = 240, width: int = 320) -> np.ndarray:
    g = np.linspace(0, 10, width)[None, :, None]
    return np.stack(
        [np.clip(frame_level(k) + g + np.zeros((height, 1, 3)), 0, 255) for k in range(n)]
    ).astype(np.uint8)


def write_ph2d_processed(
    path: Path, n: int = 10, seed: int = 0, embodiment: str = "human_zed", q=None
) -> dict:
    """A processed PH2D file of n rows as HAT writes it: image t shows the tracked pose X[t],
    action[t] = X[t] and observation.state[t] = action[t-1] (row 0 repeats X[0]). Robots: `q` =
    (measured, commanded) joint vectors (n, 26) replace the joint columns."""
    tr = example_tracking(n, seed=seed)
    X = ph2d_vectors(tr)
    act = X.copy()
    obs = np.concatenate([X[:1], X[:-1]])
    if q is not None:  # robot: joint logs (measured, commanded)
        obs[:, 100:126], act[:, 100:126] = q
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f["observation.state"] = obs
        f["action"] = act
        rows = jpeg_rows(level_frames(n))
        f["observation.image.left"] = rows
        f["observation.image.right"] = rows
        f.attrs["sim"] = False
        f.attrs["description"] = "pour water into the bowl"
        f.attrs["embodiment"] = embodiment
    return {"path": path, "tracking": tr}


def write_ph2d_raw_human(
    folder: Path, name: str = "rec0", n30: int = 10, seed: int = 0, gap_at: int | None = None
) -> dict:
    """A raw PH2D human recording: tracking at 60 Hz, stereo video at 30 fps with jittered stamps."""
    n60 = 2 * n30 - 1
    tr = example_tracking(n60, rate=60.0, seed=seed)
    t = np.arange(n60) / 60.0 + 100.0
    if gap_at is not None:
        t[gap_at:] += 0.5
    Wc = canonical_world(tr)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.hdf5"
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        f["obs/timestamp"] = t
        f["action/cmd/head_mat"] = tr.head
        for s, side in enumerate(("left", "right")):
            W = np.tile(np.eye(4), (n60, 1, 1))
            W[:, :3, :3] = Wc[:, s, :3, :3] @ INSPIRE_TO_CANONICAL.T
            W[:, :3, 3] = Wc[:, s, :3, 3] - tr.head[:, :3, 3]
            pts = np.repeat(tr.landmarks[:, s, :1], 25, axis=1) + rng.normal(0, 0.02, (n60, 25, 3))
            for k, j in enumerate((0, 6, 11, 21, 4, 9, 14, 19, 24)):
                pts[:, j] = tr.landmarks[:, s, k]
            kp = np.einsum("tji,tkj->tki", W[:, :3, :3], pts - Wc[:, s, None, :3, 3])
            f[f"action/cmd/rel_{side}_wrist_mat"] = W
            f[f"action/cmd/rel_{side}_hand_keypoints"] = kp
    frames = level_frames(n30, 36, 96)  # side by side: left half is the head image
    vt = 100.0 + np.arange(n30) / 30.0 + np.r_[0.0, rng.uniform(-0.004, 0.004, n30 - 2), 0.0]
    encode_video(folder / f"{name}_stereo.mp4", frames)
    write_json(folder / f"{name}_vid_timestamps.json", vt.tolist())
    write_json(folder / f"{name}_meta.json", {"description": "fold the towel", "embodiment": "human"})
    return {"path": path, "tracking30": example_tracking(n30, seed=seed)}


# ---------------------------------------------------------------------------------------------- robots
def smooth_q(robot, n: int, seed: int) -> np.ndarray:
    """A smooth in-limit joint trajectory (T, nq): cosine blend between random configurations."""
    rng = np.random.default_rng(seed)
    a, b = robot.random_q(2, rng, margin=0.1)
    w = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, n))[:, None]
    return robot.apply_mimic((1 - w) * a + w * b)


def write_actionnet(
    folder: Path, robot, ep_id: str = "ep_000", n: int = 10, seed: int = 0, prompt: str = "hand over the box"
) -> dict:
    """An ActionNet episode: `<id>.hdf5` (/state,/action robot+hand, /timestamp in ns) + top camera mp4."""
    from datetime import datetime

    folder.mkdir(parents=True, exist_ok=True)
    q = smooth_q(robot, n + 1, seed)
    qs, qa = q[:-1], q[1:]  # commanded = next measured, as a tracking controller would
    t0 = 1.75e9 + seed
    t = t0 + np.arange(n) / 30.0
    path = folder / f"{ep_id}.hdf5"
    with h5py.File(path, "w") as f:
        for grp, qq in (("state", qs), ("action", qa)):
            f[f"{grp}/robot"] = robot.q_to_vector("actionnet_robot", qq)
            f[f"{grp}/hand"] = robot.q_to_vector("actionnet_hand", qq)
            f[f"{grp}/pose"] = np.zeros((n, 27 if grp == "state" else 24))
        f["timestamp"] = np.round(t * 1e9).astype(np.int64)
    top = folder / ep_id / "top"
    top.mkdir(parents=True, exist_ok=True)
    level_video(top / "rgb.mp4", n, 80, 128)
    rng = np.random.default_rng(seed)
    vt = t + np.r_[0.0, rng.uniform(-0.003, 0.003, n - 2), 0.0]
    stamps = [datetime.fromtimestamp(x, UTC).strftime("%Y-%m-%dT%H-%M-%S_%f") for x in vt]
    write_json(top / "timestamps.json", stamps)
    meta = folder / "metadata.json"
    entries = json.loads(meta.read_text()) if meta.is_file() else []
    entries.append({"id": ep_id, "prompt": prompt})
    write_json(meta, entries)
    return {"path": path, "q_state": qs, "q_action": qa}


def robot_truth(robot, vector_names, vectors_s, vectors_a):
    """Expected (state, action) (T,59) of joint vectors: FK in the state's episode world."""
    import dataclasses

    from innon.space import episode_world_frame

    def q_of(vs):
        q = None
        for name, v in zip(vector_names, vs):
            q = robot.vector_to_q(name, v, q_base=q)
        return q

    ss, sa = robot.forward_state(q_of(vectors_s)), robot.forward_state(q_of(vectors_a))
    T = episode_world_frame(np.asarray(ss.head))
    out = []
    for st in (ss, sa):
        vec, _ = dataclasses.replace(st, head=T @ np.asarray(st.head)).to_flat()
        out.append(np.asarray(vec))
    return out


# ---------------------------------------------------------------------------------------------- on-task
def avp25(landmarks9: np.ndarray, rng) -> np.ndarray:
    """(N,9,3) innon landmarks -> (N,25,3) Vision Pro hand joints (unused joints near the wrist)."""
    pts = np.repeat(landmarks9[:, :1], 25, axis=1) + rng.normal(0, 0.02, (landmarks9.shape[0], 25, 3))
    for k, j in enumerate((0, 6, 11, 21, 4, 9, 14, 19, 24)):
        pts[:, j] = landmarks9[:, k]
    return pts


def write_visionpro(folder: Path, name: str = "take0", n: int = 10, seed: int = 0, size=(60, 80)) -> dict:
    """A Vuer frame log (.jsonl, ARKit y-up, column-major matrices) + head video at 30 fps."""
    tr = example_tracking(n, seed=seed)
    to_arkit = np.linalg.inv(ARKIT_TO_ZUP)
    cam = to_arkit @ tr.head @ np.linalg.inv(ARKIT_CAMERA_TO_HEAD)
    rng = np.random.default_rng(seed)
    t = 5.0 + np.arange(n) / 30.0
    folder.mkdir(parents=True, exist_ok=True)
    lines = []
    for i in range(n):
        rec = {"timestamp": t[i], "camera": {"matrix": cam[i].T.reshape(-1).tolist()}}
        for s, side in enumerate(("left", "right")):
            lm = avp25(tr.landmarks[i : i + 1, s], rng)[0] @ to_arkit[:3, :3].T
            rec[f"{side}Landmarks"] = lm.tolist()
            rec[f"{side}Hand"] = np.eye(4).reshape(-1).tolist()
        lines.append(json.dumps(rec))
    (folder / f"{name}.jsonl").write_text("\n".join(lines) + "\n")
    h, w = size
    K = np.array([[60.0, 0, w / 2], [0, 60.0, h / 2], [0, 0, 1]])
    level_video(folder / f"{name}.mp4", n, h, w)
    write_json(folder / f"{name}_timestamps.json", t.tolist())
    write_json(folder / f"{name}_meta.json", {"description": "stack the blocks", "intrinsics": K.tolist()})
    return {"tracking": tr, "K": K}


def write_aria(folder: Path, n: int = 10, seed: int = 0, drop_left_at: int | None = None) -> dict:
    """An Aria MPS-style recording: device trajectory at 60 Hz (quaternions), hand CSV at 30 Hz, rgb.mp4."""
    import csv

    from innon.space.rotations import matrix_to_quat

    HEAD_FROM_OPENCV = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
    n60 = 2 * n - 1
    tr60 = example_tracking(n60, rate=60.0, seed=seed)
    tr = example_tracking(n, seed=seed)
    device60 = tr60.head @ np.linalg.inv(HEAD_FROM_OPENCV)
    device = tr.head @ np.linalg.inv(HEAD_FROM_OPENCV)
    folder.mkdir(parents=True, exist_ok=True)
    t60 = 2_000_000 + np.round(np.arange(n60) / 60.0 * 1e6).astype(np.int64)
    q = matrix_to_quat(device60[:, :3, :3])
    with open(folder / "closed_loop_trajectory.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["graph_uid", "tracking_timestamp_us", "utc_timestamp_ns"]
            + [f"t{a}_world_device" for a in "xyz"]
            + [f"q{a}_world_device" for a in "xyzw"]
        )
        for i in range(n60):
            w.writerow(["uid", t60[i], 0, *device60[i, :3, 3], q[i, 1], q[i, 2], q[i, 3], q[i, 0]])
    mps_of = (5, 8, 11, 17, 0, 1, 2, 3, 4)  # MPS index of each innon landmark
    t30 = 2_000_000 + np.round(np.arange(n) / 30.0 * 1e6).astype(np.int64)
    rng = np.random.default_rng(seed)
    header = ["tracking_timestamp_us"]
    for side in ("left", "right"):
        header += [f"{side}_tracking_confidence"] + [
            f"t{a}_{side}_landmark_{i}_device" for i in range(21) for a in "xyz"
        ]
    with open(folder / "hand_tracking_results.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for i in range(n):
            row = [t30[i]]
            inv = np.linalg.inv(device[i])
            for s, side in enumerate(("left", "right")):
                pts = rng.normal(0, 0.05, (21, 3)) + tr.landmarks[i, s, 0]
                for k, j in enumerate(mps_of):
                    pts[j] = tr.landmarks[i, s, k]
                dev = pts @ inv[:3, :3].T + inv[:3, 3]
                conf = -1.0 if (side == "left" and i == drop_left_at) else 0.9
                row += [conf] + dev.reshape(-1).tolist()
            w.writerow(row)
    level_video(folder / "rgb.mp4", n, 48, 48)
    write_json(folder / "rgb_timestamps.json", (t30 * 1e-6).tolist())
    write_json(folder / "meta.json", {"description": "open the drawer"})
    return {"tracking": tr}
