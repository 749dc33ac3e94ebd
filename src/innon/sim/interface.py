"""The robot interface a deployment runtime drives, and its MuJoCo implementation.

`RobotInterface` is what `innon run` needs from a robot, real or simulated: the joint order,
joint positions and velocities, joint position targets, a clock at the control rate, camera
images and a close. A real robot implements the same methods over its own SDK (docs/SIM.md).

`MujocoRobot` is a fixed-base robot in MuJoCo with a position actuator (PD: kp, kv) on every
controlled joint, gravity compensation on the robot's bodies (so light gains hold the arms up,
as a real robot's low-level controller does), physics at a fixed timestep and control at the
robot rate (30 Hz by default: `step()` runs ``physics_substeps`` physics steps). Robot geoms do
not collide with each other or the table (visual-only), so targets are tracked without contact
effects; with ``hand_contacts`` the hands' geoms touch the table's free objects, so a hand can
push, grasp and lift them.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from .camera import HEAD_CAMERA, HEAD_TO_CAMERA, CameraSpec, mat_to_quat
from .scene import Scene, SceneConfig, build_scene, robot_source
from .tabletop import HAND_BIT, TabletopConfig, add_tabletop, fit_table


class RobotInterface(abc.ABC):
    """A robot driven by joint position targets at a fixed control rate."""

    joint_names: tuple[str, ...]
    control_rate: float  # Hz

    @abc.abstractmethod
    def read_joint_positions(self) -> np.ndarray:
        """(nq,) measured joint positions in `joint_names` order (rad or m)."""

    @abc.abstractmethod
    def read_joint_velocities(self) -> np.ndarray:
        """(nq,) measured joint velocities (rad/s or m/s)."""

    @abc.abstractmethod
    def send_joint_targets(self, q: np.ndarray) -> None:
        """Command (nq,) joint position targets; applied until the next command."""

    @abc.abstractmethod
    def step(self) -> float:
        """Advance to the next control tick (simulate it, or wait for it); returns the robot time (s)."""

    @abc.abstractmethod
    def get_images(self) -> dict[str, np.ndarray]:
        """Camera images by name, RGB uint8 (H, W, 3); ``head`` is 240 x 320."""

    def close(self) -> None:  # noqa: B027 - optional for implementations without resources
        """Release hardware or renderer resources."""

    @property
    def nq(self) -> int:
        return len(self.joint_names)

    def observe(self) -> dict[str, Any]:
        return {
            "q": self.read_joint_positions(),
            "dq": self.read_joint_velocities(),
            "images": self.get_images(),
        }

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class MujocoRobotConfig:
    control_rate: float = 30.0
    physics_substeps: int = 16  # physics dt = 1 / (control_rate * substeps) ~ 2.1 ms at 30 Hz
    kp: float = 150.0  # N m / rad (arms, torso, legs)
    kv: float = 8.0  # N m s / rad
    hand_kp: float = 40.0  # joints of the robot config's left_hand / right_hand groups
    hand_kv: float = 2.0
    gains: tuple[tuple[str, float, float], ...] = ()  # (joint name, kp, kv) overrides
    armature: float = 0.05  # reflected rotor inertia added to every controlled joint (stabilises light links)
    gravity_compensation: bool = True
    realtime: bool = False  # step() sleeps to keep wall time in step with robot time
    camera: CameraSpec = HEAD_CAMERA
    tabletop: TabletopConfig | None = TabletopConfig()
    head_link: str | None = None  # None: the robot config's head link (or a link named like a head)
    head_offset: tuple[tuple[float, ...], ...] | None = None  # 4x4 head frame in the head link
    hand_contacts: bool = True  # hand geoms (links below the config's wrist links) touch table objects
    # the head camera shows the arms and hands only, as the human view draws only forearms and
    # hands (so the two views differ in whose arm is in them, not in a trunk the human lacks)
    head_camera_arms_only: bool = True
    hand_friction: float = 1.5
    # contact friction as MuJoCo recommends for grasping: elliptic cones with friction "harder"
    # than the normal force (impratio > 1; not recommended with pyramidal cones). With MuJoCo's
    # defaults (pyramidal, 1) a held object creeps out of a grasp under friction alone. Here, not
    # in the evaluation's TaskEnv alone, so that every simulator (the serve one too) grasps alike
    friction_cone: str = "elliptic"  # or "pyramidal"
    impratio: float = 10.0


def _head_frame(robot: Any, cfg: MujocoRobotConfig, body_names: list[str]) -> tuple[str, np.ndarray]:
    if cfg.head_link is not None:
        link = cfg.head_link
        offset = np.eye(4) if cfg.head_offset is None else np.asarray(cfg.head_offset, dtype=np.float64)
        return link, offset
    head = getattr(getattr(robot, "config", None), "head", None)
    if head is not None:
        return head.link, head.offset.matrix()
    for cand in ("head_camera", "head_link", "head", "head_pitch_link", "logo_link", "torso_link"):
        if cand in body_names:
            return cand, np.eye(4)
    raise ValueError(
        f"robot {getattr(robot, 'name', robot)}: no head link found; set MujocoRobotConfig.head_link"
    )


_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}


class MujocoRobot(RobotInterface):
    """A robot (an `innon.robots` robot, a `RobotSource` or a description path) simulated in MuJoCo."""

    def __init__(
        self, robot: Any, cfg: MujocoRobotConfig = MujocoRobotConfig(), q0: np.ndarray | None = None
    ):
        if cfg.friction_cone not in _CONES:
            raise ValueError(
                f"MujocoRobotConfig.friction_cone must be one of {tuple(_CONES)}, got {cfg.friction_cone!r}"
            )
        self.cfg = cfg
        self.source = robot_source(robot)
        self.name = self.source.name
        self.joint_names = self.source.joint_names
        self.control_rate = float(cfg.control_rate)
        prefix = f"{self.name}/"
        body_names = _body_names(self.source)
        self._head_link, head_offset = _head_frame(robot, cfg, body_names)
        if self._head_link not in body_names:
            raise ValueError(
                f"robot {self.name}: head link {self._head_link!r} is not a link of the description"
            )
        R_cam = head_offset[:3, :3] @ HEAD_TO_CAMERA
        cam_quat = mat_to_quat(R_cam)

        groups = getattr(getattr(robot, "config", None), "groups", None) or {}
        hand_joints = set(groups.get("left_hand", ())) | set(groups.get("right_hand", ()))
        overrides = {name: (kp, kv) for name, kp, kv in cfg.gains}

        def gains(jn: str) -> tuple[float, float]:
            if jn in overrides:
                return overrides[jn]
            return (cfg.hand_kp, cfg.hand_kv) if jn in hand_joints else (cfg.kp, cfg.kv)

        hand_links = hand_links_of(robot, self.source.description_path)
        arm_links = arm_links_of(robot, self.source.description_path) if cfg.head_camera_arms_only else set()
        mimic = _mimic_joints(self.source.description_path)
        # mimic joints follow their source through the description's equality constraints
        self.actuated = tuple(jn for jn in self.joint_names if jn not in mimic)

        def extra(spec: mujoco.MjSpec) -> None:
            spec.option.timestep = 1.0 / (self.control_rate * cfg.physics_substeps)
            spec.option.cone = _CONES[cfg.friction_cone]
            spec.option.impratio = float(cfg.impratio)
            for b in spec.bodies:
                if b.name.startswith(prefix) and cfg.gravity_compensation:
                    b.gravcomp = 1.0
            if arm_links:
                for b in spec.bodies:
                    if b.name.startswith(prefix) and b.name[len(prefix) :] not in arm_links:
                        for g in b.geoms:
                            g.group = 3  # not drawn by MuJoCo's default visual options
                spec.geom(prefix + "pedestal").group = 3
            if cfg.hand_contacts and cfg.tabletop is not None:
                for b in spec.bodies:
                    if b.name.startswith(prefix) and b.name[len(prefix) :] in hand_links:
                        for g in b.geoms:
                            # touches objects only (their conaffinity has the hand bit), not the table
                            g.contype, g.conaffinity = HAND_BIT, 0
                            g.condim = 4
                            g.friction = [cfg.hand_friction, 0.02, 0.002]
            for jn in self.actuated:
                j = spec.joint(prefix + jn)
                j.armature = max(j.armature, cfg.armature)
                a = spec.add_actuator(name=prefix + jn, target=prefix + jn, trntype=mujoco.mjtTrn.mjTRN_JOINT)
                kp, kv = gains(jn)
                a.set_to_position(kp=kp, kv=kv)
                if j.range[0] < j.range[1]:
                    a.ctrlrange = list(j.range)
                    a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            spec.body(prefix + self._head_link).add_camera(
                name=prefix + "head",
                pos=list(head_offset[:3, 3]),
                quat=list(cam_quat),
                fovy=float(cfg.camera.fovy),
            )
            if cfg.tabletop is not None:
                add_tabletop(spec, cfg.tabletop)
                spec.delete(spec.camera("head"))  # the tabletop's world camera: the robot has its own

        scene_cfg = SceneConfig(offscreen=(max(cfg.camera.width, 640), max(cfg.camera.height, 480)))
        self.scene: Scene = build_scene([self.source], scene_cfg, extra=extra)
        m, d = self.model, self.data = self.scene.model, self.scene.data
        placed = self.scene.robots[self.name]
        self._qadr, self._dadr = placed.qpos_adr, placed.dof_adr
        self.lower, self.upper = placed.lower, placed.upper
        self._act = np.array([m.actuator(prefix + jn).id for jn in self.actuated], dtype=int)
        self._act_cols = np.array([self.joint_names.index(jn) for jn in self.actuated], dtype=int)
        self._cam = m.camera(prefix + "head").id
        q_init = self.source.nominal_q if q0 is None else np.asarray(q0, dtype=np.float64)
        if q_init is None:
            q_init = np.clip(np.zeros(self.nq), self.lower, self.upper)
        d.qpos[self._qadr] = q_init
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        if cfg.tabletop is not None:
            # the head at the room origin (like a human's), the table at the same place relative to it
            head = d.cam_xpos[self._cam].copy()
            m.body_pos[placed.root_body] -= np.array([head[0], head[1], 0.0])
            mujoco.mj_forward(m, d)
            fit_table(self.scene, float(d.cam_xpos[self._cam][2]), cfg.tabletop)
        self._target = np.clip(q_init, self.lower, self.upper)
        self.data.ctrl[self._act] = self._target[self._act_cols]
        mujoco.mj_forward(m, d)
        self._renderer: mujoco.Renderer | None = None
        self._wall0 = time.monotonic()
        self._sim0 = float(d.time)

    # --- RobotInterface
    def read_joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    def read_joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self._dadr].copy()

    def send_joint_targets(self, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.nq,):
            raise ValueError(f"robot {self.name}: joint targets have shape {q.shape}, expected ({self.nq},)")
        # never pass NaN to the simulator: a non-finite entry keeps its previous target
        q = np.where(np.isfinite(q), q, self._target)
        self._target = np.clip(q, self.lower, self.upper)
        self.data.ctrl[self._act] = self._target[self._act_cols]

    def step(self) -> float:
        mujoco.mj_step(self.model, self.data, nstep=self.cfg.physics_substeps)
        if not np.isfinite(self.data.qpos).all():
            raise FloatingPointError(f"robot {self.name}: simulation diverged at t={self.data.time:.3f}s")
        if self.cfg.realtime:
            ahead = (self.data.time - self._sim0) - (time.monotonic() - self._wall0)
            if ahead > 0:
                time.sleep(ahead)
        return float(self.data.time)

    def get_images(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(
                self.model, height=self.cfg.camera.height, width=self.cfg.camera.width
            )
        self._renderer.update_scene(self.data, camera=self._cam)
        return {"head": self._renderer.render().copy()}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- extras for the demo and tests
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def target(self) -> np.ndarray:
        return self._target.copy()

    def head_pose(self) -> np.ndarray:
        """(4, 4) head frame H (x forward, y left, z up) in the room, from the head camera."""
        T = np.eye(4)
        T[:3, :3] = self.data.cam_xmat[self._cam].reshape(3, 3) @ HEAD_TO_CAMERA.T
        T[:3, 3] = self.data.cam_xpos[self._cam]
        return T

    def play(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Kinematic replay of q (T, nq) (no physics): head images (T, 240, 320, 3) and head
        poses (T, 4, 4) in the room, e.g. to render a robot episode for a dataset. The robot's
        state is restored afterwards."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.nq:
            raise ValueError(f"robot {self.name}: q must be (T, {self.nq}), got {q.shape}")
        saved_q, saved_v = self.data.qpos.copy(), self.data.qvel.copy()
        images = np.empty((len(q), self.cfg.camera.height, self.cfg.camera.width, 3), np.uint8)
        heads = np.empty((len(q), 4, 4))
        try:
            for t in range(len(q)):
                self.data.qpos[self._qadr] = np.clip(
                    np.where(np.isfinite(q[t]), q[t], self._target), self.lower, self.upper
                )
                mujoco.mj_kinematics(self.model, self.data)
                mujoco.mj_camlight(self.model, self.data)
                heads[t] = self.head_pose()
                images[t] = self.get_images()["head"]
        finally:
            self.data.qpos[:], self.data.qvel[:] = saved_q, saved_v
            mujoco.mj_forward(self.model, self.data)
        return images, heads

    def reset(self, q: np.ndarray | None = None) -> None:
        q = self._target if q is None else np.clip(np.asarray(q, dtype=np.float64), self.lower, self.upper)
        self.data.qpos[self._qadr] = q
        self.data.qvel[:] = 0.0
        self.send_joint_targets(q)
        mujoco.mj_forward(self.model, self.data)


def _mimic_joints(path) -> set[str]:
    import xml.etree.ElementTree as ET

    if not str(path).lower().endswith(".urdf"):
        return set()
    return {j.get("name") for j in ET.parse(path).getroot().findall("joint") if j.find("mimic") is not None}


def _links_below(path, roots) -> set[str]:
    import xml.etree.ElementTree as ET

    children: dict[str, list[str]] = {}
    for j in ET.parse(path).getroot().findall("joint"):
        children.setdefault(j.find("parent").get("link"), []).append(j.find("child").get("link"))
    out, todo = set(), list(roots)
    while todo:
        link = todo.pop()
        out.add(link)
        todo += children.get(link, [])
    return out


def hand_links_of(robot: Any, path) -> set[str]:
    """Links at and below the robot config's wrist links (URDF descriptions; else none)."""
    hands = getattr(getattr(robot, "config", None), "hands", None)
    if not hands or not str(path).lower().endswith(".urdf"):
        return set()
    return _links_below(path, [h.wrist_link for h in hands.values()])


def hand_links_by_side(robot: Any, path) -> dict[str, set[str]]:
    """``{side: links at and below that hand's wrist link}`` (URDF descriptions; else empty)."""
    hands = getattr(getattr(robot, "config", None), "hands", None)
    if not hands or not str(path).lower().endswith(".urdf"):
        return {}
    return {side: _links_below(path, [h.wrist_link]) for side, h in hands.items()}


def arm_links_of(robot: Any, path) -> set[str]:
    """Links moved by the robot config's arm groups (the child links of their joints and below)."""
    import xml.etree.ElementTree as ET

    groups = getattr(getattr(robot, "config", None), "groups", None) or {}
    arm_joints = set(groups.get("left_arm", ())) | set(groups.get("right_arm", ()))
    if not arm_joints or not str(path).lower().endswith(".urdf"):
        return set()
    roots = [
        j.find("child").get("link")
        for j in ET.parse(path).getroot().findall("joint")
        if j.get("name") in arm_joints
    ]
    return _links_below(path, roots)


def _body_names(src) -> list[str]:
    import xml.etree.ElementTree as ET

    p = src.description_path
    if str(p).lower().endswith(".urdf"):
        return [link.get("name") for link in ET.parse(p).getroot().findall("link")]
    from .description import load_description

    m = load_description(p).compile()
    return [m.body(i).name for i in range(m.nbody)]
