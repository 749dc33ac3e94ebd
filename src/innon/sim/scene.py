"""MuJoCo scenes built with `mujoco.MjSpec`: one or several fixed-base robots on a floor.

A robot enters a scene as a `RobotSource` (its description file and the joint order of its
trajectories q (T, nq)); `innon.robots` robots are accepted directly. Several robots are
attached with name prefixes (``<name>/``) and spaced along y, like the paper's retargeting
figure. After compiling, each robot is lifted so its lowest point (at its nominal posture)
touches the floor, and the figure camera is placed to see them all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .description import DescriptionError, Geoms, load_description


@dataclass(frozen=True)
class RobotSource:
    """What a scene needs from a robot: a description file and the order of its joints."""

    name: str
    description_path: Path
    joint_names: tuple[str, ...]
    nominal_q: np.ndarray | None = None


def robot_source(
    robot: Any, joint_names: Sequence[str] | None = None, name: str | None = None
) -> RobotSource:
    """A `RobotSource` from an `innon.robots` robot, a `RobotSource`, or a description path.

    For a bare path without ``joint_names``, the order is MuJoCo's (every hinge/slide joint).
    """
    if isinstance(robot, RobotSource):
        return robot
    if hasattr(robot, "description_path") and hasattr(robot, "joint_names"):
        nominal = getattr(robot, "nominal_q", None)
        return RobotSource(
            name=name or str(robot.name),
            description_path=Path(robot.description_path),
            joint_names=tuple(robot.joint_names),
            nominal_q=None if nominal is None else np.asarray(nominal, dtype=np.float64),
        )
    path = Path(robot)
    if joint_names is None:
        spec = load_description(path, geoms="collision")
        m = spec.compile()
        joint_names = [
            m.joint(j).name
            for j in range(m.njnt)
            if int(m.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        ]
    return RobotSource(name=name or path.stem, description_path=path, joint_names=tuple(joint_names))


@dataclass(frozen=True)
class SceneConfig:
    floor: bool = True
    spacing: float | None = None  # metres between robots along y; None: from their widths
    margin: float = 0.25  # extra gap between robots when spacing is automatic
    offscreen: tuple[int, int] = (1920, 1080)  # largest (width, height) rendered offscreen
    geoms: Geoms = "visual"
    skybox: bool = True
    shadows: bool = True  # one shadow-casting light (software GL: shadows cost ~a third of a frame)
    # robots shorter than `pedestal_below` (upper bodies) stand on a pedestal bringing their top
    # to `pedestal_height`; legged robots stand on the floor
    pedestal_below: float = 1.1
    pedestal_height: float = 1.45
    camera_azimuth: float = 20.0  # degrees: the figure camera's view, turned from straight ahead (+x)
    camera_elevation: float = 12.0  # degrees above the robots' centre


@dataclass
class PlacedRobot:
    source: RobotSource
    prefix: str
    root_body: int
    qpos_adr: np.ndarray  # (nq,) qpos address of each joint, in source.joint_names order
    dof_adr: np.ndarray  # (nq,) dof address of each joint
    joint_ids: np.ndarray  # (nq,)
    lower: np.ndarray
    upper: np.ndarray


@dataclass
class Scene:
    """A compiled scene; `set_q` poses a robot from a q in its own joint order."""

    spec: mujoco.MjSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    robots: dict[str, PlacedRobot] = field(default_factory=dict)
    figure_camera: str = "figure"

    def set_q(self, name: str, q: np.ndarray) -> None:
        r = self.robots[name]
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (len(r.qpos_adr),):
            raise ValueError(f"robot {name}: q has shape {q.shape}, expected ({len(r.qpos_adr)},)")
        self.data.qpos[r.qpos_adr] = np.where(np.isfinite(q), q, self.data.qpos[r.qpos_adr])

    def pose(self, qs: dict[str, np.ndarray], t: int | None = None) -> None:
        """Set every named robot's q (frame ``t`` of (T, nq) arrays, or (nq,) arrays) and run FK."""
        for name, q in qs.items():
            self.set_q(name, q if t is None else q[t])
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def body_pose(self, body: str | int) -> np.ndarray:
        """(4, 4) world pose of a body at the current kinematics."""
        b = self.model.body(body).id if isinstance(body, str) else body
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[b].reshape(3, 3)
        T[:3, 3] = self.data.xpos[b]
        return T


def _add_environment(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    spec.visual.global_.offwidth = int(cfg.offscreen[0])
    spec.visual.global_.offheight = int(cfg.offscreen[1])
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.quality.shadowsize = 2048
    if cfg.skybox:
        spec.add_texture(
            name="sky",
            type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
            rgb1=[0.55, 0.65, 0.8],
            rgb2=[0.1, 0.1, 0.15],
            width=256,
            height=256,
        )
    if cfg.floor:
        spec.add_texture(
            name="floor_tex",
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            rgb1=[0.32, 0.34, 0.38],
            rgb2=[0.42, 0.44, 0.48],
            width=256,
            height=256,
        )
        mat = spec.add_material(name="floor_mat", texrepeat=[6, 6], reflectance=0.0)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor_tex"
        spec.worldbody.add_geom(
            name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], material="floor_mat"
        )
    spec.worldbody.add_light(name="key", pos=[2.0, -1.5, 3.5], dir=[-0.5, 0.4, -1.0], castshadow=cfg.shadows)
    spec.worldbody.add_light(name="fill", pos=[-2.0, 2.0, 3.0], dir=[0.5, -0.5, -1.0], castshadow=False)


def _joint_table(model: mujoco.MjModel, src: RobotSource, prefix: str) -> tuple[np.ndarray, ...]:
    ids, qadr, dadr = [], [], []
    missing = []
    for jn in src.joint_names:
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + jn)
        if j < 0:
            missing.append(jn)
            continue
        ids.append(j)
        qadr.append(model.jnt_qposadr[j])
        dadr.append(model.jnt_dofadr[j])
    if missing:
        raise DescriptionError(
            f"{src.description_path}: robot {src.name}: joints not in the description: {missing[:8]}"
        )
    ids = np.array(ids, dtype=int)
    rng = model.jnt_range[ids]
    limited = model.jnt_limited[ids].astype(bool)
    lower = np.where(limited, rng[:, 0], -np.inf)
    upper = np.where(limited, rng[:, 1], np.inf)
    return ids, np.array(qadr, dtype=int), np.array(dadr, dtype=int), lower, upper


def _subtree_geoms(model: mujoco.MjModel, root: int) -> np.ndarray:
    body = np.arange(model.nbody)
    inside = np.zeros(model.nbody, dtype=bool)
    inside[root] = True
    for b in body[1:]:  # parents precede children in MuJoCo's body order
        if inside[model.body_parentid[b]]:
            inside[b] = True
    return np.flatnonzero(inside[model.geom_bodyid])


def geom_extent(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """(2, 3) axis-aligned world bounds [min, max] of ``geoms`` at the current kinematics."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in geoms:
        R = data.geom_xmat[g].reshape(3, 3)
        p = data.geom_xpos[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = model.geom_dataid[g]
            a, n = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
            v = model.mesh_vert[a : a + n] @ R.T + p
            lo, hi = np.minimum(lo, v.min(0)), np.maximum(hi, v.max(0))
        else:
            # oriented box of the geom's own AABB
            c, half = model.geom_aabb[g][:3], model.geom_aabb[g][3:]
            corners = c + half * np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
            v = corners @ R.T + p
            lo, hi = np.minimum(lo, v.min(0)), np.maximum(hi, v.max(0))
    return np.stack([lo, hi])


def look_at_quat(
    pos: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """Quaternion (w, x, y, z) of a MuJoCo camera at ``pos`` looking at ``target`` (camera -z)."""
    z = np.asarray(pos, float) - np.asarray(target, float)
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.stack([x, y, z], axis=1).reshape(-1))
    return q


def build_scene(
    robots: Sequence[Any],
    cfg: SceneConfig = SceneConfig(),
    extra: Any = None,
) -> Scene:
    """A compiled scene with ``robots`` (sources, `innon.robots` robots or paths) side by side.

    ``extra(spec)`` may add more to the spec before compiling (a table, objects, cameras).
    Robots are at their nominal posture (or zeros), feet on the floor, spaced along +y so that
    from the figure camera (in front of them, looking back along -x) they read left to right
    in the given order.
    """
    sources = [robot_source(r) for r in robots]
    names = [s.name for s in sources]
    if len(set(names)) != len(names):
        raise ValueError(f"robot names must be unique in a scene: {names}")
    spec = mujoco.MjSpec()
    spec.modelname = "innon_scene"
    spec.compiler.degree = False
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    _add_environment(spec, cfg)
    roots = {}
    for s in sources:
        child = load_description(s.description_path, cfg.geoms)
        roots[s.name] = child.worldbody.first_body().name
        frame = spec.worldbody.add_frame()
        frame.attach_body(child.worldbody.first_body(), f"{s.name}/", "")
        # sized and placed by `arrange` (hidden until then)
        spec.worldbody.add_geom(
            name=f"{s.name}/pedestal",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[1e-3] * 3,
            pos=[0, 0, -1],
            rgba=[0.3, 0.3, 0.33, 1],
            contype=0,
            conaffinity=0,
        )
    spec.worldbody.add_camera(name="figure", pos=[3.0, 0.0, 1.2], quat=[1, 0, 0, 0], fovy=40.0)
    if extra is not None:
        extra(spec)
    try:
        model = spec.compile()
    except ValueError as e:
        raise DescriptionError(f"scene with {names}: MuJoCo compile failed ({e})") from e
    data = mujoco.MjData(model)
    scene = Scene(spec=spec, model=model, data=data)
    for s in sources:
        prefix = f"{s.name}/"
        root = model.body(prefix + roots[s.name]).id
        ids, qadr, dadr, lower, upper = _joint_table(model, s, prefix)
        scene.robots[s.name] = PlacedRobot(s, prefix, root, qadr, dadr, ids, lower, upper)
        q0 = s.nominal_q if s.nominal_q is not None else np.clip(np.zeros(len(ids)), lower, upper)
        scene.set_q(s.name, q0)
    arrange(scene, cfg)
    return scene


def arrange(scene: Scene, cfg: SceneConfig = SceneConfig()) -> None:
    """Lift each robot onto the floor, space them along y and aim the figure camera at them."""
    m, d = scene.model, scene.data
    mujoco.mj_kinematics(m, d)
    extents = {}
    for name, r in scene.robots.items():
        extents[name] = geom_extent(m, d, _subtree_geoms(m, r.root_body))
    widths = [e[1, 1] - e[0, 1] for e in extents.values()]
    spacing = cfg.spacing if cfg.spacing is not None else (max(widths, default=0.5) + cfg.margin)
    n = len(scene.robots)
    for k, (name, r) in enumerate(scene.robots.items()):
        e = extents[name]
        y_target = -(n - 1) / 2 * spacing + k * spacing
        height = e[1, 2] - e[0, 2]
        lift = cfg.pedestal_height - height if cfg.floor and height < cfg.pedestal_below else 0.0
        m.body_pos[r.root_body] += np.array(
            [
                -(e[0, 0] + e[1, 0]) / 2,
                y_target - (e[0, 1] + e[1, 1]) / 2,
                (lift - e[0, 2]) if cfg.floor else 0.0,
            ]
        )
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{name}/pedestal")
        if g >= 0 and lift > 0:
            # under the root link's own shapes (the pelvis), not under hanging arms
            own = np.flatnonzero(m.geom_bodyid == r.root_body)
            mujoco.mj_kinematics(m, d)
            base = geom_extent(m, d, own) if len(own) else geom_extent(m, d, _subtree_geoms(m, r.root_body))
            top = float(base[0, 2])
            half = np.maximum(
                np.array([(base[1, 0] - base[0, 0]) / 2, (base[1, 1] - base[0, 1]) / 2, top / 2]), 0.05
            )
            m.geom_size[g] = half
            m.geom_pos[g] = [(base[0, 0] + base[1, 0]) / 2, (base[0, 1] + base[1, 1]) / 2, top / 2]
            m.geom_rbound[g] = float(np.linalg.norm(half))
    mujoco.mj_kinematics(m, d)
    if n:
        ext = geom_extent(
            m, d, np.concatenate([_subtree_geoms(m, r.root_body) for r in scene.robots.values()])
        )
        centre = ext.mean(0)
        size = ext[1] - ext[0]
        cam = m.camera("figure")
        fovy = np.deg2rad(m.cam_fovy[cam.id])
        aspect = cfg.offscreen[0] / cfg.offscreen[1] if cfg.offscreen[1] else 16 / 9
        # distance that fits the height and the (aspect-scaled) width, plus a margin
        dist = 1.3 * max(size[2] / 2, size[1] / 2 / min(aspect, 16 / 9)) / np.tan(fovy / 2) + size[0] / 2
        target = centre
        az, el = np.deg2rad(cfg.camera_azimuth), np.deg2rad(cfg.camera_elevation)
        pos = centre + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        m.cam_pos[cam.id] = pos
        m.cam_quat[cam.id] = look_at_quat(pos, target)
        mujoco.mj_camlight(m, d)
