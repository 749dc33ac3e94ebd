"""Episodes in the Rerun viewer (`innon dataset view --rerun`, `innon retarget --rerun`).

rerun-sdk is an optional dependency (``pip install 'innon[viz]'``), imported only here, inside
the functions. What one episode becomes (entity paths; ``/`` is Rerun's root):

    info                             instruction, embodiment, source, file, frames (markdown, static)
    head/image                       the head camera, one JPEG per frame
    head/image/keypoints             the dataset's 2D wrists and fingertips (`observation.keypoints_2d`)
    head/image/fingers               wrist -> tip segments in the image
    world                            the episode world W (z up), static view coordinates
    world/human/{head,left_wrist,right_wrist}   the frames as 3D axes (hidden while masked)
    world/human/fingertips           the ten tips as points, in W
    world/human/fingers              wrist -> tip segments
    world/robot/...                  robot episodes: the robot's description, posed per frame
    gripper/{left,right}             the gripper distances
    state/<slot>/<component>         every state dimension; a masked frame is a gap in its line

Timelines: ``time`` (the episode's timestamps, seconds) and ``frame`` (the frame index).

Keypoints are drawn as the dataset stores them: the converters projected them with each source's
camera (intrinsics after the crop and resize); the unified dataset keeps the projections, not the
intrinsics, so the viewer shows exactly what training sees. Masked slots are logged as Rerun
``Clear``s, which its plots draw as holes in the line; a frame whose wrist is masked shows no
wrist axes and no tips of that hand.

Robots are loaded by Rerun from their URDF (``rerun.urdf.UrdfTree``: meshes and primitives, the
static joint placements) and animated with one transform per moving joint and frame. Their
posture is the recorded joints where the dataset has them (``innon run`` writes
``joints/episode_XXXXXX.npz`` beside its unified dataset), else the robot's exact inverse of the
recorded state (``Robot.inverse``, ``source="robot"``): converted robot datasets keep the
human-centric state, not the joints. The robot's root is placed so that its head frame at the
first frame coincides with the recorded head, so the robot and the skeleton overlap where the
state is the robot's own forward kinematics.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from innon.errors import UserError
from innon.space import FINGERS, SIDES, SLOTS, HumanCentricState

# the rerun-sdk versions this module is written against: rerun.urdf.UrdfTree with
# compute_transform_columns and named transform frames arrived in 0.46
RERUN_SPEC = ">=0.46,<0.47"
JPEG_QUALITY = 90
AXIS_LENGTH = 0.08  # m, the head and wrist axes
TIP_RADIUS = 0.008  # m
SIDE_COLOURS = {"left": (255, 110, 90), "right": (80, 160, 255)}


class ViewerError(UserError):
    """rerun-sdk missing or too old, or a viewer that cannot be reached."""


def require_rerun():
    """The ``rerun`` module, or a ViewerError that says how to install it."""
    try:
        import rerun as rr
    except ImportError as e:
        raise ViewerError(
            f"the Rerun viewer needs rerun-sdk{RERUN_SPEC}: pip install 'innon[viz]' ({e})"
        ) from None
    major_minor = tuple(int(x) for x in rr.__version__.split(".")[:2])
    if major_minor < (0, 46):
        raise ViewerError(f"rerun-sdk {rr.__version__} is too old: pip install 'rerun-sdk{RERUN_SPEC}'")
    return rr


@dataclass
class Timeline:
    """The episode's clock: seconds and frame indices (T,)."""

    seconds: np.ndarray
    frames: np.ndarray | None = None  # None: 0..T-1

    def __post_init__(self) -> None:
        self.seconds = np.asarray(self.seconds, np.float64)
        self.frames = np.asarray(
            np.arange(len(self.seconds)) if self.frames is None else self.frames, np.int64
        )

    def __len__(self) -> int:
        return len(self.seconds)

    def columns(self, rows=None) -> list:
        rr = require_rerun()
        s, f = (self.seconds, self.frames) if rows is None else (self.seconds[rows], self.frames[rows])
        return [rr.TimeColumn("time", duration=s), rr.TimeColumn("frame", sequence=f)]


# --------------------------------------------------------------------------- pieces


def _forward_fill(poses: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Invalid frames take the last valid pose (identity before the first): the axes are hidden
    there, but a transform is still needed by what hangs below it."""
    T = len(poses)
    idx = np.where(valid, np.arange(T), -1)
    idx = np.maximum.accumulate(idx)
    out = np.where((idx >= 0)[:, None, None], poses[np.maximum(idx, 0)], np.eye(4))
    return out


def _quat(poses: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 4) quaternions x, y, z, w (Rerun's order)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(poses, np.float64)[..., :3, :3]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(R.shape[:-2] + (4,))


def log_frames(
    rec, path: str, poses: np.ndarray, valid: np.ndarray, tl: Timeline, length: float = AXIS_LENGTH
):
    """3D axes of a frame (T, 4, 4) at ``path``; hidden (axis length 0) where not valid."""
    rr = require_rerun()
    p = _forward_fill(np.asarray(poses, np.float64), np.asarray(valid, bool))
    cols = tl.columns()
    rec.send_columns(path, cols, rr.Transform3D.columns(translation=p[:, :3, 3], quaternion=_quat(p)))
    rec.send_columns(path, cols, rr.TransformAxes3D.columns(axis_length=np.where(valid, length, 0.0)))


def log_points(rec, path: str, points: np.ndarray, valid: np.ndarray, colours: np.ndarray, tl: Timeline,
               radius: float = TIP_RADIUS, two_d: bool = False):  # fmt: skip
    """Per frame the valid points of (T, P, D) with colours (P, 3) (a frame may have none)."""
    rr = require_rerun()
    lens = valid.sum(1)
    pts = points[valid]
    col = np.broadcast_to(colours, points.shape[:2] + (3,))[valid].astype(np.uint8)
    kind = rr.Points2D if two_d else rr.Points3D
    radii = np.broadcast_to(np.asarray(radius, np.float32), points.shape[:2])[valid]
    rec.send_columns(path, tl.columns(), kind.columns(positions=pts, colors=col, radii=radii).partition(lens))


def log_segments(rec, path: str, a: np.ndarray, b: np.ndarray, valid: np.ndarray, colours: np.ndarray,
                 tl: Timeline, two_d: bool = False):  # fmt: skip
    """Per frame a segment a[t, k] -> b[t, k] for every valid (t, k); (T, K, D) each."""
    rr = require_rerun()
    lens = valid.sum(1)
    strips = np.stack([a[valid], b[valid]], 1)  # (n, 2, D)
    col = np.broadcast_to(colours, valid.shape + (3,))[valid].astype(np.uint8)
    kind = rr.LineStrips2D if two_d else rr.LineStrips3D
    rec.send_columns(path, tl.columns(), kind.columns(strips=list(strips), colors=col).partition(lens))


def log_series(rec, path: str, values: np.ndarray, valid: np.ndarray, tl: Timeline) -> None:
    """One scalar time series (T,): valid frames as values, the others as Clears (gaps)."""
    rr = require_rerun()
    valid = np.asarray(valid, bool)
    if valid.any():
        rec.send_columns(
            path, tl.columns(valid), rr.Scalars.columns(scalars=np.asarray(values, np.float64)[valid])
        )
    if (~valid).any():
        rec.send_columns(
            path, tl.columns(~valid), rr.Clear.columns(is_recursive=[False] * int((~valid).sum()))
        )


def _component_names(slot) -> list[str]:
    if "fingertips" in slot.name:
        return [f"{f}.{a}" for f in FINGERS for a in "xyz"]
    if slot.size == 3:
        return list("xyz")
    if slot.size == 6:
        return [f"r{i}" for i in range(6)]
    return ["value"]


def state_entities() -> list[tuple[str, int]]:
    """(entity path, state index) of every state dimension: ``state/<slot>/<component>``."""
    out = []
    for s in SLOTS:
        for i, c in enumerate(_component_names(s)):
            out.append((f"state/{s.name}/{c}", s.start + i))
    return out


def log_state_series(rec, state: np.ndarray, mask: np.ndarray, tl: Timeline, prefix: str = "") -> None:
    """Every state dimension and the gripper distances as time series (masked frames: gaps)."""
    from innon.space import layout

    for path, d in state_entities():
        log_series(rec, prefix + path, state[:, d], mask[:, d], tl)
    for s in SIDES:
        g = layout.GRIPPER[s]
        log_series(rec, f"{prefix}gripper/{s}", state[:, g], mask[:, g], tl)


@dataclass
class Skeleton:
    """The human-centric state as world-frame poses and points."""

    head: np.ndarray  # (T, 4, 4)
    wrists: np.ndarray  # (T, 2, 4, 4)
    tips: np.ndarray  # (T, 2, 5, 3)
    head_valid: np.ndarray  # (T,)
    wrist_valid: np.ndarray  # (T, 2)
    tip_valid: np.ndarray  # (T, 2, 5)

    @classmethod
    def from_state(
        cls, state: np.ndarray, mask: np.ndarray, world_from: np.ndarray | None = None
    ) -> Skeleton:
        st = HumanCentricState.from_flat(np.asarray(state, np.float64), np.asarray(mask, bool))
        head = np.asarray(st.head)
        if world_from is not None:
            head = np.asarray(world_from, np.float64) @ head
        hv = np.asarray(st.head_valid())
        wv = np.asarray(st.wrist_valid()) & hv[:, None]  # wrists are head-relative
        tv = np.asarray(st.tip_valid()) & wv[:, :, None]
        wrists = head[:, None] @ np.asarray(st.wrists)
        tips = (
            np.asarray(st.fingertips) @ np.swapaxes(wrists[:, :, :3, :3], -1, -2) + wrists[:, :, None, :3, 3]
        )
        return cls(head, wrists, tips, hv, wv, tv)


def log_skeleton(rec, path: str, sk: Skeleton, tl: Timeline) -> None:
    """Head and wrist axes, tips and wrist -> tip segments under ``path``."""
    log_frames(rec, f"{path}/head", sk.head, sk.head_valid, tl, length=1.5 * AXIS_LENGTH)
    for i, s in enumerate(SIDES):
        log_frames(rec, f"{path}/{s}_wrist", sk.wrists[:, i], sk.wrist_valid[:, i], tl)
    T = len(tl)
    colours = np.array([[SIDE_COLOURS[s]] * 5 for s in SIDES], np.uint8).reshape(10, 3)
    tips = sk.tips.reshape(T, 10, 3)
    valid = sk.tip_valid.reshape(T, 10)
    log_points(rec, f"{path}/fingertips", tips, valid, colours, tl)
    wrist_pos = np.repeat(sk.wrists[:, :, :3, 3], 5, axis=1)  # (T, 10, 3)
    log_segments(rec, f"{path}/fingers", wrist_pos, tips, valid, colours, tl)


def log_image_keypoints(rec, path: str, frames: np.ndarray, keypoints: np.ndarray, tl: Timeline,
                        quality: int = JPEG_QUALITY) -> None:  # fmt: skip
    """The head images as JPEGs at ``path`` and the 2D keypoints (T, 24) drawn over them."""
    from PIL import Image

    from .viz import COLOURS

    rr = require_rerun()
    blobs = []
    for f in frames:  # JPEG encoding is per image; everything else here is batched
        b = io.BytesIO()
        Image.fromarray(np.asarray(f, np.uint8)).save(b, format="JPEG", quality=quality)
        blobs.append(b.getvalue())
    rec.send_columns(
        path, tl.columns(), rr.EncodedImage.columns(blob=blobs, media_type=["image/jpeg"] * len(blobs))
    )
    T = len(tl)
    kp = np.asarray(keypoints, np.float64).reshape(T, 2, 6, 2)
    ok = np.isfinite(kp).all(-1)  # (T, 2, 6)
    colours = np.concatenate([COLOURS[:, :1].repeat(1, 1), COLOURS[:, 1:].repeat(5, 1)], 1)  # (2, 6, 3)
    radii = np.array([3.0] + [2.0] * 5, np.float32)[None].repeat(2, 0)  # pixels
    log_points(rec, f"{path}/keypoints", kp.reshape(T, 12, 2), ok.reshape(T, 12), colours.reshape(12, 3), tl,
               radius=radii.reshape(12), two_d=True)  # fmt: skip
    seg_ok = ok[:, :, :1] & ok[:, :, 1:]  # (T, 2, 5)
    wrist = np.repeat(kp[:, :, :1], 5, axis=2)
    log_segments(rec, f"{path}/fingers", wrist.reshape(T, 10, 2), kp[:, :, 1:].reshape(T, 10, 2),
                 seg_ok.reshape(T, 10), COLOURS[:, 1].repeat(5, 0), tl, two_d=True)  # fmt: skip


# --------------------------------------------------------------------------- robots


def upright_alignment(target: np.ndarray, source: np.ndarray) -> np.ndarray:
    """The z-rotation + translation that moves pose ``source`` (4, 4) onto ``target``'s position
    with the same heading (forward x projected on the ground): for placing a robot beside
    human motion without tilting it by the human head's pitch."""

    def yaw(T):
        x = T[:3, 0]
        return np.arctan2(x[1], x[0]) if np.hypot(x[0], x[1]) > 1e-6 else 0.0

    a = yaw(target) - yaw(source)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = target[:3, 3] - R @ source[:3, 3]
    return out


def log_robot(rec, path: str, robot, q: np.ndarray, tl: Timeline, world_from_root: np.ndarray,
              name: str | None = None) -> dict[str, Any]:  # fmt: skip
    """The robot's description (loaded by Rerun from its URDF) under ``path``, its root placed at
    ``world_from_root`` (4, 4) in ``path``'s parent entity frame, posed by q (T, nq) per frame.

    -> {"urdf", "joints" (the animated joint names), "frame_prefix"}."""
    rr = require_rerun()
    q = np.asarray(q, np.float64)
    prefix = f"{name or robot.name}/"
    tree = rr.urdf.UrdfTree.from_file_path(
        str(robot.description_path), entity_path_prefix=path, frame_prefix=prefix,
        static_transform_entity_path=f"{path}/tf_static",
    )  # fmt: skip
    tree.log_to_recording(rec)
    parent = "tf#/" + path.strip("/").rsplit("/", 1)[0] if "/" in path.strip("/") else "tf#/"
    X = np.asarray(world_from_root, np.float64)
    rec.log(
        f"{path}/placement",
        rr.Transform3D(translation=X[:3, 3], quaternion=rr.Quaternion(xyzw=_quat(X)), parent_frame=parent,
                       child_frame=prefix + tree.root_link().name),
        static=True,
    )  # fmt: skip
    col = {n: i for i, n in enumerate(robot.joint_names)}
    animated = []
    cols = tl.columns()
    for j in tree.joints():
        if j.num_values != 1 or j.name not in col:
            continue
        rec.send_columns(
            f"{path}/joints/{j.name}", cols, j.compute_transform_columns(q[:, col[j.name]], clamp=False)
        )
        animated.append(j.name)
    return {"urdf": str(robot.description_path), "joints": animated, "frame_prefix": prefix}


def recorded_joints(root: Path, episode: int, robot, length: int) -> tuple[np.ndarray, str] | None:
    """q (T, nq) in the robot's joint order from ``ROOT/joints/episode_XXXXXX.npz`` (the raw joint
    log `innon run` writes beside its dataset), or None when there is none that fits."""
    p = Path(root) / "joints" / f"episode_{episode:06d}.npz"
    if not p.is_file():
        return None
    with np.load(p, allow_pickle=False) as z:
        if "q" not in z or "joint_names" not in z:
            return None
        q, names = np.asarray(z["q"], np.float64), [str(n) for n in z["joint_names"]]
    if q.ndim != 2 or q.shape[0] != length or sorted(names) != sorted(robot.joint_names):
        return None
    order = [names.index(n) for n in robot.joint_names]
    return q[:, order], str(p)


def robot_posture(root: Path, episode: int, robot, state: np.ndarray, mask: np.ndarray):
    """(q (T, nq), how it was obtained): the recorded joints, else the robot's exact inverse."""
    rec = recorded_joints(root, episode, robot, len(state))
    if rec is not None:
        return rec[0], f"recorded joints ({rec[1]})"
    q = robot.inverse(np.asarray(state, np.float64), np.asarray(mask, bool))
    return q, "the dataset records no joints: posed by the robot's exact inverse of the recorded state"


def robot_placement(robot, q: np.ndarray, head_world: np.ndarray, exact: bool = True) -> np.ndarray:
    """world_from_root (4, 4) putting the robot's head (FK of q[0]) on ``head_world`` (4, 4):
    exactly (robot data: the state is the robot's own FK) or upright (human motion)."""
    head_root = np.asarray(robot.frames(np.asarray(q[:1], np.float64))[0][0])
    if exact:
        return np.asarray(head_world, np.float64) @ np.linalg.inv(head_root)
    return upright_alignment(np.asarray(head_world, np.float64), head_root)


# --------------------------------------------------------------------------- recordings


@dataclass
class Recording:
    """A rerun RecordingStream that goes to a file (atomically) or to a spawned viewer."""

    application: str
    save: Path | None = None
    spawn: bool = False
    blueprint: Any = None
    rec: Any = None
    _tmp: Path | None = None

    def __enter__(self):
        rr = require_rerun()
        self.rec = rr.RecordingStream(self.application)
        if self.save is not None:
            self.save = Path(self.save)
            self.save.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.save.with_name(f".{self.save.name}.tmp-{os.getpid()}")
            self.rec.save(str(self._tmp), default_blueprint=self.blueprint)
        elif self.spawn:
            try:
                self.rec.spawn(default_blueprint=self.blueprint)
            except Exception as e:  # no display, no viewer binary, a port in use
                raise ViewerError(f"cannot start the Rerun viewer ({e}); write a file with --save FILE.rrd "
                                  "and open it with `rerun FILE.rrd`") from None  # fmt: skip
        return self.rec

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.rec.flush()
            self.rec.disconnect()
        finally:
            if self._tmp is not None:
                if exc_type is None:
                    os.replace(self._tmp, self.save)
                else:
                    self._tmp.unlink(missing_ok=True)


# the robots' collision shapes (Rerun's URDF loader logs them too) stay out of the 3D views
NO_COLLISION = "- /world/**/collision_geometries/**"


def episode_blueprint(with_image: bool = True, robot: bool = False):
    """Head camera, the 3D world (seen from behind the head's right shoulder) and the episode
    text on top; one plot per state slot below."""
    import rerun.blueprint as rrb

    series = [rrb.TimeSeriesView(origin="/gripper", name="gripper")]
    series += [rrb.TimeSeriesView(origin=f"/state/{s.name}", name=s.name) for s in SLOTS]
    # W: the head at the origin facing +x, the hands ~0.4 m ahead and below; a robot reaches down
    eye = rrb.EyeControls3D(position=[0.95, -0.95, 0.25] if robot else [-0.5, -0.35, 0.3],
                            look_target=[0.35, 0.0, -0.45 if robot else -0.3], eye_up=[0.0, 0.0, 1.0])  # fmt: skip
    top = [rrb.Spatial3DView(origin="/world", name="world (W)", contents=["$origin/**", NO_COLLISION],
                             eye_controls=eye)]  # fmt: skip
    if with_image:
        top.insert(0, rrb.Spatial2DView(origin="/head/image", name="head camera"))
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                *top,
                rrb.TextDocumentView(origin="/info", name="episode"),
                column_shares=[3, 3, 1][: len(top) + 1],
            ),  # fmt: skip
            rrb.Tabs(*series),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _info_text(root, k: int, ep: dict, robot_note: str) -> str:
    lines = [
        f"# {Path(root).name} · episode {k}",
        "",
        f"**instruction**: {ep.get('instruction', '')}",
        "",
        f"**embodiment**: {ep.get('embodiment', '')}",
        "",
        f"**source**: {ep.get('source', '')} · `{ep.get('original_file', '')}`",
        "",
        f"**frames**: {ep.get('length', '')}",
    ]
    if robot_note:
        lines += ["", f"**robot**: {robot_note}"]
    return "\n".join(lines)


@dataclass
class EpisodeView:
    """What `view_episode` logged (also printed by the command)."""

    episode: int
    frames: int
    embodiment: str
    instruction: str
    robot: str = ""  # how the robot was posed, or why it is not shown ("" for human episodes)
    robot_joints: list[str] = field(default_factory=list)
    saved: Path | None = None


def log_episode(rec, root: Path, k: int, robot_assets: Path | None = None, with_robot: bool = True,
                quality: int = JPEG_QUALITY) -> EpisodeView:  # fmt: skip
    """Everything of episode ``k`` of the unified dataset ``root`` into ``rec`` (see the module docstring)."""
    from innon.space.keys import HEAD_IMAGE, KEYPOINTS, OBS_STATE, OBS_STATE_MASK

    from .lerobot import LeRobotDataset

    rr = require_rerun()
    ds = LeRobotDataset(root)
    ep = ds.episode(k)
    fr = ds.frames(k)
    state, mask = np.asarray(fr[OBS_STATE], np.float64), np.asarray(fr[OBS_STATE_MASK], bool)
    tl = Timeline(fr["timestamp"], fr.get("frame_index"))
    view = EpisodeView(k, len(tl), str(ep.get("embodiment", "")), str(ep.get("instruction", "")))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    sk = Skeleton.from_state(state, mask)
    log_skeleton(rec, "world/human", sk, tl)
    log_state_series(rec, state, mask, tl)
    if HEAD_IMAGE in ds.image_keys:
        log_image_keypoints(rec, "head/image", ds.video_frames(k), fr[KEYPOINTS], tl, quality)
    if with_robot and view.embodiment not in ("", "human"):
        view.robot, view.robot_joints = _log_episode_robot(
            rec, root, k, view.embodiment, robot_assets, state, mask, sk, tl
        )
    rec.log(
        "info",
        rr.TextDocument(_info_text(root, k, ep, view.robot), media_type=rr.MediaType.MARKDOWN),
        static=True,
    )
    return view


def _log_episode_robot(rec, root, k, name, assets, state, mask, sk: Skeleton, tl) -> tuple[str, list[str]]:
    from innon.robots import AssetNotFoundError, RobotConfigError, load_robot

    try:
        robot = load_robot(name, assets=assets, allow_download=False)
    except (AssetNotFoundError, RobotConfigError, FileNotFoundError) as e:
        return f"not shown: robot '{name}' cannot be loaded ({e}); pass --robot-assets DIR", []
    q, how = robot_posture(root, k, robot, state, mask)
    first = int(np.argmax(sk.head_valid)) if sk.head_valid.any() else 0
    X = robot_placement(robot, q[first : first + 1], sk.head[first], exact=True)
    info = log_robot(rec, "world/robot", robot, q, tl, X)
    return f"{robot.name}, {how}", info["joints"]


def view_episode(root: Path, k: int, save: Path | None = None, spawn: bool = True,
                 robot_assets: Path | None = None, with_robot: bool = True) -> EpisodeView:  # fmt: skip
    """Episode ``k`` of ``root`` to a .rrd file (``save``) or a spawned Rerun viewer."""
    from .lerobot import HEAD_IMAGE, LeRobotDataset

    require_rerun()
    ds = LeRobotDataset(root)
    with_image = HEAD_IMAGE in ds.image_keys
    robot = with_robot and str(ds.episode(k).get("embodiment", "human")) not in ("", "human")
    r = Recording(f"innon dataset view {Path(root).name}", save=save, spawn=spawn and save is None,
                  blueprint=episode_blueprint(with_image, robot))  # fmt: skip
    with r as rec:
        view = log_episode(rec, Path(root), k, robot_assets, with_robot)
    view.saved = Path(save) if save is not None else None
    return view


# --------------------------------------------------------------------------- retargeting


def retarget_blueprint(names: Sequence[str], spacing: float = 0.9):
    """The scene seen from the front (the human faces +x, the robots stand along -y) with the
    scene text beside it; each robot's joint trajectories in tabs below."""
    import rerun.blueprint as rrb

    series = [rrb.TimeSeriesView(origin=f"/joints/{n}", name=f"{n} joints") for n in names]
    mid = -spacing * len(names) / 2
    eye = rrb.EyeControls3D(position=[1.4 + 0.45 * len(names), mid - 0.5, 0.3], look_target=[0.0, mid, -0.5],
                            eye_up=[0.0, 0.0, 1.0])  # fmt: skip
    view = rrb.Spatial3DView(origin="/world", name="human and robots", contents=["$origin/**", NO_COLLISION],
                             eye_controls=eye)  # fmt: skip
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(view, rrb.TextDocumentView(origin="/info", name="scene"), column_shares=[5, 1]),
            rrb.Tabs(*series),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def log_retarget(rec, state: np.ndarray, mask: np.ndarray, robots: Sequence[Any], qs: dict[str, np.ndarray],
                 tl: Timeline, spacing: float = 0.9, source: str = "") -> dict[str, dict[str, Any]]:  # fmt: skip
    """The human-centric sequence (``world/human``) and each robot's retargeted posture
    (``world/robots/<name>``: its description posed by q, and its own forward-kinematics
    skeleton) side by side along -y, each robot's head at the first frame level with the human's."""
    rr = require_rerun()
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    sk = Skeleton.from_state(state, mask)
    log_skeleton(rec, "world/human", sk, tl)
    first = int(np.argmax(sk.head_valid)) if sk.head_valid.any() else 0
    out = {}
    for i, r in enumerate(robots):
        q = np.asarray(qs[r.name], np.float64)
        target = sk.head[first].copy()
        target[1, 3] -= (i + 1) * spacing
        X = robot_placement(r, q[first : first + 1], target, exact=False)
        path = f"world/robots/{r.name}"
        out[r.name] = log_robot(rec, f"{path}/model", r, q, tl, X)
        hc, hmask = r.forward(q)
        base = np.asarray(r.frames(q[:1])[1][0])
        log_skeleton(rec, f"{path}/skeleton", Skeleton.from_state(hc, hmask, world_from=X @ base), tl)
        for j, n in enumerate(r.joint_names):
            log_series(rec, f"joints/{r.name}/{n}", q[:, j], np.ones(len(q), bool), tl)
    text = [f"# retargeting {source}".rstrip(), "", f"**frames**: {len(tl)}", "",
            "**human-centric sequence**: world/human (y = 0)", ""]  # fmt: skip
    text += [f"**{r.name}**: world/robots/{r.name} (y = -{(i + 1) * spacing:g} m): the description posed by "
             "the retargeted joints, and its own forward-kinematics skeleton" for i, r in enumerate(robots)]  # fmt: skip
    rec.log(
        "info",
        rr.TextDocument("\n\n".join(t for t in text if t), media_type=rr.MediaType.MARKDOWN),
        static=True,
    )
    return out


def view_retarget(state, mask, robots, qs, fps: float = 30.0, save: Path | None = None, spawn: bool = True,
                  source: str = ""):  # fmt: skip
    """`log_retarget` into a .rrd file or a spawned viewer -> the per-robot info."""
    tl = Timeline(np.arange(len(state)) / fps)
    r = Recording("innon retarget", save=save, spawn=spawn and save is None,
                  blueprint=retarget_blueprint([x.name for x in robots]))  # fmt: skip
    with r as rec:
        return log_retarget(rec, state, mask, robots, qs, tl, source=source)


# --------------------------------------------------------------------------- the viewer itself


def viewer_executable() -> str:
    """The ``rerun`` viewer binary: on PATH, else beside this Python (an unactivated venv)."""
    import shutil
    import sys

    found = shutil.which("rerun")
    if found:
        return found
    here = Path(sys.executable).parent / "rerun"
    if here.is_file():
        return str(here)
    raise ViewerError("the Rerun viewer binary `rerun` is not on PATH (it comes with rerun-sdk)")


class HeadlessViewer:
    """A Rerun viewer without a window (``rr.Viewer.spawn(headless=True)``) with ``path`` open:
    screenshots, its view reports and its own transform graph. Needs a Vulkan driver; on a
    machine without a GPU, Mesa's software one (``apt-get install mesa-vulkan-drivers``)."""

    def __init__(self, path: str | Path, port: int | None = None, timeout_s: float = 60.0):
        self.path, self.port, self.timeout_s = Path(path).resolve(), port, timeout_s
        self.viewer = None

    def __enter__(self):
        import socket
        import time

        rr = require_rerun()
        if self.port is None:
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                self.port = s.getsockname()[1]
        try:
            self.viewer = rr.Viewer.spawn(headless=True, port=self.port, hide_welcome_screen=True,
                                          executable_path=viewer_executable())  # fmt: skip
            self.viewer.open(str(self.path))
            t0 = time.monotonic()
            while self.viewer.get_state().loading and time.monotonic() - t0 < self.timeout_s:
                time.sleep(0.2)
        except Exception as e:
            self.__exit__(None, None, None)
            raise ViewerError(f"the headless Rerun viewer failed ({type(e).__name__}: {e}); it needs a "
                              "Vulkan driver (CPU only: apt-get install mesa-vulkan-drivers)") from None  # fmt: skip
        return self

    def __exit__(self, *exc) -> None:
        if self.viewer is not None:
            try:
                self.viewer.quit()
            except Exception:  # the viewer died already
                pass
            self.viewer = None

    def at(self, frame: int, settle_s: float = 1.0) -> None:
        """Put the time cursor on ``frame`` (paused) and let the viewer paint."""
        import time

        self.viewer.set_time("frame", sequence=int(frame), play_state="paused")
        time.sleep(settle_s)

    def reports(self) -> dict[str, list]:
        """{view name: its warnings and errors} for the views that have any."""
        return {v.name: v.reports for v in self.viewer.get_state().views if v.reports}

    def screenshot(self, png: str | Path) -> Path:
        png = Path(png).resolve()
        png.parent.mkdir(parents=True, exist_ok=True)
        self.viewer.save_screenshot(str(png))
        return png

    def pose(self, frame: str, root: str = "tf#/world") -> np.ndarray:
        """The pose (4, 4) of the transform frame ``frame`` in ``root`` at the time cursor, composed
        from the viewer's own transform graph (what it draws the frame's geometry with)."""
        g = self.viewer.get_transform_graph(include_transforms=True)
        up = {e["child"]: (e["parent"], np.asarray(e["source"]["parent_from_child"], np.float64))
              for e in g["edges"] if "parent_from_child" in e.get("source", {})}  # fmt: skip
        P, cur = np.eye(4), frame
        for _ in range(1000):
            if cur == root:
                return P
            if cur not in up:
                raise KeyError(
                    f"the viewer's transform graph has no path from {frame!r} to {root!r} (stuck at {cur!r})"
                )
            parent, M = up[cur]
            P, cur = M @ P, parent
        raise RuntimeError("transform frames form a cycle")


# --------------------------------------------------------------------------- reading back


def read_rrd(path: str | Path) -> dict[str, list]:
    """{entity path: [pyarrow RecordBatch per chunk]} of a .rrd file, read with rerun's own reader
    (the tests)."""
    rr = require_rerun()
    out: dict[str, list] = {}
    for c in rr.chunk.RrdReader(str(path)).store().stream().to_chunks():
        out.setdefault(str(c.entity_path), []).append(c.to_record_batch())
    return out


def column(batches: list, name: str) -> list:
    """The values of column ``name`` over an entity's chunks (rows of the chunks holding it), sorted by ``frame``."""
    rows = []
    for b in batches:
        if name not in b.schema.names:
            continue
        vals = b.column(name).to_pylist()
        keys = b.column("frame").to_pylist() if "frame" in b.schema.names else [None] * len(vals)
        rows += list(zip(keys, vals))
    if rows and rows[0][0] is not None:
        rows.sort(key=lambda r: r[0])
    return [v for _, v in rows]


def column_frames(batches: list, name: str) -> np.ndarray:
    """The ``frame`` index of every row that holds column ``name``."""
    out = []
    for b in batches:
        if name in b.schema.names and "frame" in b.schema.names:
            out += b.column("frame").to_pylist()
    return np.sort(np.asarray(out, np.int64))


def compose_frame(tables: dict[str, list], frame: str, t: int, root: str = "tf#/world") -> np.ndarray:
    """The pose (4, 4) of the named transform ``frame`` in ``root`` at frame index ``t``, composed
    from the recording's frame-to-frame transforms (static ones, overridden by temporal ones at
    the latest row at or before ``t``) — what the viewer does to place a robot link."""
    from scipy.spatial.transform import Rotation

    rel: dict[str, tuple[str, np.ndarray]] = {}
    temporal: dict[str, tuple[int, str, np.ndarray]] = {}
    for batches in tables.values():
        for b in batches:
            names = b.schema.names
            if "Transform3D:child_frame" not in names or "Transform3D:parent_frame" not in names:
                continue
            # only the columns needed: to_pylist of a nanosecond duration ("time") fails without pandas
            d = {c: b.column(c).to_pylist() for c in names if c.startswith("Transform3D:") or c == "frame"}
            n = b.num_rows
            frames = d.get("frame", [None] * n)
            for r in range(n):
                child, parent = d["Transform3D:child_frame"][r][0], d["Transform3D:parent_frame"][r][0]
                M = np.eye(4)
                tr = d.get("Transform3D:translation", [None] * n)[r]
                if tr:
                    M[:3, 3] = tr[0]
                qu = d.get("Transform3D:quaternion", [None] * n)[r]
                if qu:
                    M[:3, :3] = Rotation.from_quat(qu[0]).as_matrix()
                if frames[r] is None:
                    rel[child] = (parent, M)
                elif frames[r] <= t and (child not in temporal or temporal[child][0] <= frames[r]):
                    temporal[child] = (frames[r], parent, M)
    for child, (_, parent, M) in temporal.items():
        rel[child] = (parent, M)
    P = np.eye(4)
    cur = frame
    for _ in range(1000):
        if cur == root:
            return P
        if cur not in rel:
            raise KeyError(f"transform frame {cur!r} is not connected to {root!r}")
        parent, M = rel[cur]
        P = M @ P
        cur = parent
    raise RuntimeError("transform frames form a cycle")
