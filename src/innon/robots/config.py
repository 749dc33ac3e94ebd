"""Robot configs: one YAML file per robot, loaded into typed frozen dataclasses.

A config names frames and joints of a description file (URDF); it holds no code. Every field
is checked against the description when a robot is loaded (`innon.robots.load_robot`), and
errors name the config file and the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from innon.space import FINGERS, SIDES

CONFIG_DIR = Path(__file__).parent / "configs"
PACKAGE_ASSETS = Path(__file__).parent / "assets"
HAND_SLOTS = ("index", "middle", "little")


class RobotConfigError(ValueError):
    """A config problem; the message names the config file and the field."""

    def __init__(self, source: str, field_name: str, problem: str):
        self.source, self.field, self.problem = source, field_name, problem
        super().__init__(f"{source}: field '{field_name}': {problem}")


@dataclass(frozen=True)
class Offset:
    """A fixed rigid offset: translation (m) and URDF-style roll-pitch-yaw (rad)."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        r, p, y = self.rpy
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        T = np.eye(4)
        T[:3, :3] = Rz @ Ry @ Rx
        T[:3, 3] = self.xyz
        return T


@dataclass(frozen=True)
class Description:
    path: str  # relative to an assets root (or to the package's assets when builtin)
    builtin: bool = False  # shipped inside innon (src/innon/robots/assets)
    repository: str = ""  # official repository URL
    repository_path: str = ""  # path of the file inside that repository
    url: str = ""  # direct download URL of the description file


@dataclass(frozen=True)
class HeadConfig:
    link: str
    offset: Offset = Offset()


@dataclass(frozen=True)
class Fingertip:
    link: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # tip point in the link frame


@dataclass(frozen=True)
class Gripper:
    """Parallel gripper: distance = distance0 + (q - position0) * (distance1 - distance0) / (position1 - position0)."""

    joint: str
    position: tuple[float, float]  # two joint values...
    distance: tuple[float, float]  # ...and the thumb-index-equivalent distances (m) they give

    def to_distance(self, q):
        (q0, q1), (d0, d1) = self.position, self.distance
        return d0 + (q - q0) * (d1 - d0) / (q1 - q0)

    def to_position(self, d):
        (q0, q1), (d0, d1) = self.position, self.distance
        return q0 + (d - d0) * (q1 - q0) / (d1 - d0)


@dataclass(frozen=True)
class HandConfig:
    wrist_link: str
    mcp: dict[str, str]  # index, middle, little -> link (landmarks of the canonical wrist frame)
    correction: Offset = Offset()  # applied after the landmark frame: T_wrist = T_landmarks @ correction
    fingertips: dict[str, Fingertip] | None = None  # thumb..little; None for a gripper
    scale: dict[str, float] = field(default_factory=dict)  # per finger: robot / human size
    gripper: Gripper | None = None


@dataclass(frozen=True)
class Mimic:
    joint: str
    source: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class VectorEntry:
    """One entry of an external joint vector: q[joint] = scale * x + offset."""

    joint: str
    scale: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Workspace:
    """Where human wrists go on this robot (human sources only), shoulder to shoulder.

    A human wrist is taken relative to the human's shoulder (``human_shoulder``: the left one, from
    the eyes, in the gravity-aligned frame facing the head's heading; the right one mirrored), scaled
    by ``scale`` (robot / human arm length) and placed relative to the robot's shoulder (its first
    arm joint), plus ``offset``; orientations keep their heading-relative direction. ``scale`` 0
    means ``reach`` x the robot arm's length (its joint spacing) / ``human_arm``.
    """

    human_shoulder: tuple[float, float, float] = (-0.05, 0.18, -0.22)
    human_arm: float = 0.62  # m, shoulder to wrist
    reach: float = 0.85  # share of the robot arm's length a human arm maps to (scale 0)
    scale: float = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, base frame axes, left side (right mirrored)
    # roll-pitch-yaw (rad) applied in the left wrist's frame (the right one mirrored): centres the human
    # wrist orientations in a robot wrist's narrower range
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RobotConfig:
    name: str
    description: Description
    base_link: str
    head: HeadConfig
    hands: dict[str, HandConfig]
    groups: dict[str, tuple[str, ...]]  # left_arm, right_arm, left_hand, right_hand
    nominal: dict[str, float] = field(default_factory=dict)
    mimic: tuple[Mimic, ...] = ()  # added to / overriding the description's <mimic> tags
    limits: dict[str, tuple[float, float]] = field(default_factory=dict)  # tightened limits
    velocity: dict[str, float] = field(default_factory=dict)  # max joint speed overrides (rad/s, m/s)
    default_velocity: float = 3.0
    joint_vectors: dict[str, tuple[VectorEntry, ...]] = field(default_factory=dict)
    hand_objective: str = "dexpilot"
    # human sources without a workspace: wrist positions relative to the head are scaled by this
    arm_scale: float = 1.0
    workspace: Workspace | None = None  # human sources: shoulder-relative mapping of the wrists
    source: str = ""  # the YAML file it came from

    @property
    def is_gripper(self) -> dict[str, bool]:
        return {s: self.hands[s].gripper is not None for s in SIDES}


def list_configs() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def _req(d: dict, key: str, src: str, where: str):
    if not isinstance(d, dict) or key not in d:
        raise RobotConfigError(src, f"{where}{key}", "missing")
    return d[key]


def _vec3(v, src: str, where: str) -> tuple[float, float, float]:
    try:
        a = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise RobotConfigError(src, where, f"expected 3 numbers, got {v!r}") from None
    if len(a) != 3:
        raise RobotConfigError(src, where, f"expected 3 numbers, got {v!r}")
    return a


def _offset(d: Any, src: str, where: str) -> Offset:
    if d is None:
        return Offset()
    if not isinstance(d, dict) or set(d) - {"xyz", "rpy"}:
        raise RobotConfigError(src, where, f"expected {{xyz: [..], rpy: [..]}}, got {d!r}")
    return Offset(
        _vec3(d.get("xyz", (0, 0, 0)), src, f"{where}.xyz"),
        _vec3(d.get("rpy", (0, 0, 0)), src, f"{where}.rpy"),
    )


def _names(v, src: str, where: str) -> tuple[str, ...]:
    if not isinstance(v, list | tuple) or not all(isinstance(x, str) for x in v):
        raise RobotConfigError(src, where, f"expected a list of joint names, got {v!r}")
    return tuple(v)


def _hand(d: dict, src: str, side: str) -> HandConfig:
    w = f"hands.{side}."
    mcp = _req(d, "mcp", src, w)
    for k in HAND_SLOTS:
        if not isinstance(mcp, dict) or not isinstance(mcp.get(k), str):
            raise RobotConfigError(src, f"{w}mcp.{k}", "missing (a link name)")
    tips = None
    if d.get("fingertips") is not None:
        tips = {}
        for f in FINGERS:
            t = d["fingertips"].get(f)
            if t is None:
                raise RobotConfigError(src, f"{w}fingertips.{f}", "missing")
            if isinstance(t, str):
                t = {"link": t}
            tips[f] = Fingertip(
                _req(t, "link", src, f"{w}fingertips.{f}."),
                _vec3(t.get("offset", (0, 0, 0)), src, f"{w}fingertips.{f}.offset"),
            )
    grip = None
    if d.get("gripper") is not None:
        g = d["gripper"]
        pos = tuple(float(x) for x in _req(g, "position", src, f"{w}gripper."))
        dist = tuple(float(x) for x in _req(g, "distance", src, f"{w}gripper."))
        if len(pos) != 2 or len(dist) != 2 or pos[0] == pos[1] or dist[0] == dist[1]:
            raise RobotConfigError(src, f"{w}gripper", "position and distance need two distinct values each")
        grip = Gripper(_req(g, "joint", src, f"{w}gripper."), pos, dist)
    if (tips is None) == (grip is None):
        raise RobotConfigError(src, f"{w}fingertips", "give exactly one of 'fingertips' and 'gripper'")
    scale = {f: float(d.get("scale", {}).get(f, 1.0)) for f in FINGERS}
    unknown = set(d.get("scale", {})) - set(FINGERS)
    if unknown:
        raise RobotConfigError(src, f"{w}scale", f"unknown fingers {sorted(unknown)}")
    extra = set(d) - {"wrist_link", "mcp", "correction", "fingertips", "scale", "gripper"}
    if extra:
        raise RobotConfigError(src, f"hands.{side}", f"unknown keys {sorted(extra)}")
    return HandConfig(
        wrist_link=_req(d, "wrist_link", src, w),
        mcp={k: mcp[k] for k in HAND_SLOTS},
        correction=_offset(d.get("correction"), src, f"{w}correction"),
        fingertips=tips,
        scale=scale,
        gripper=grip,
    )


_TOP = {
    "name",
    "description",
    "base_link",
    "head",
    "hands",
    "groups",
    "nominal",
    "mimic",
    "limits",
    "velocity",
    "default_velocity",
    "joint_vectors",
    "hand_objective",
    "arm_scale",
    "workspace",
}


def _workspace(d: Any, src: str) -> Workspace | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise RobotConfigError(src, "workspace", f"expected a mapping, got {d!r}")
    extra = set(d) - {"human_shoulder", "human_arm", "reach", "scale", "offset", "rotation"}
    if extra:
        raise RobotConfigError(src, "workspace", f"unknown keys {sorted(extra)}")
    w = Workspace()
    num = {}
    for k in ("human_arm", "reach", "scale"):
        try:
            num[k] = float(d.get(k, getattr(w, k)))
        except (TypeError, ValueError):
            raise RobotConfigError(src, f"workspace.{k}", f"expected a number, got {d[k]!r}") from None
        if not np.isfinite(num[k]) or num[k] < 0 or (k != "scale" and num[k] == 0):
            raise RobotConfigError(src, f"workspace.{k}", f"must be positive, got {d[k]!r}")
    return Workspace(
        human_shoulder=_vec3(d.get("human_shoulder", w.human_shoulder), src, "workspace.human_shoulder"),
        offset=_vec3(d.get("offset", w.offset), src, "workspace.offset"),
        rotation=_vec3(d.get("rotation", w.rotation), src, "workspace.rotation"),
        **num,
    )


def config_from_dict(d: dict, source: str = "<dict>") -> RobotConfig:
    src = source
    if not isinstance(d, dict):
        raise RobotConfigError(src, "<root>", "expected a mapping")
    extra = set(d) - _TOP
    if extra:
        raise RobotConfigError(src, "<root>", f"unknown keys {sorted(extra)}")
    desc = _req(d, "description", src, "")
    if isinstance(desc, str):
        desc = {"path": desc}
    description = Description(
        path=str(_req(desc, "path", src, "description.")),
        builtin=bool(desc.get("builtin", False)),
        repository=str(desc.get("repository", "")),
        repository_path=str(desc.get("repository_path", "")),
        url=str(desc.get("url", "")),
    )
    head = _req(d, "head", src, "")
    head_cfg = HeadConfig(
        str(_req(head, "link", src, "head.")), _offset(head.get("offset"), src, "head.offset")
    )
    hands_d = _req(d, "hands", src, "")
    hands = {s: _hand(_req(hands_d, s, src, "hands."), src, s) for s in SIDES}
    groups_d = _req(d, "groups", src, "")
    groups = {}
    for g in ("left_arm", "right_arm", "left_hand", "right_hand"):
        groups[g] = _names(_req(groups_d, g, src, "groups."), src, f"groups.{g}")
    mimic = tuple(
        Mimic(
            str(_req(m, "joint", src, f"mimic[{i}].")),
            str(_req(m, "source", src, f"mimic[{i}].")),
            float(m.get("multiplier", 1.0)),
            float(m.get("offset", 0.0)),
        )
        for i, m in enumerate(d.get("mimic") or [])
    )
    limits = {}
    for j, v in (d.get("limits") or {}).items():
        if not isinstance(v, list | tuple) or len(v) != 2 or float(v[0]) > float(v[1]):
            raise RobotConfigError(src, f"limits.{j}", f"expected [lower, upper], got {v!r}")
        limits[j] = (float(v[0]), float(v[1]))
    vectors = {}
    for vname, entries in (d.get("joint_vectors") or {}).items():
        ents = []
        for i, e in enumerate(entries):
            if isinstance(e, str):
                e = {"joint": e}
            ents.append(
                VectorEntry(
                    str(_req(e, "joint", src, f"joint_vectors.{vname}[{i}].")),
                    float(e.get("scale", 1.0)),
                    float(e.get("offset", 0.0)),
                )
            )
        vectors[vname] = tuple(ents)
    objective = str(d.get("hand_objective", "dexpilot"))
    if objective not in ("vector", "dexpilot"):
        raise RobotConfigError(src, "hand_objective", f"expected 'vector' or 'dexpilot', got {objective!r}")
    return RobotConfig(
        name=str(_req(d, "name", src, "")),
        description=description,
        base_link=str(_req(d, "base_link", src, "")),
        head=head_cfg,
        hands=hands,
        groups=groups,
        nominal={str(k): float(v) for k, v in (d.get("nominal") or {}).items()},
        mimic=mimic,
        limits=limits,
        velocity={str(k): float(v) for k, v in (d.get("velocity") or {}).items()},
        default_velocity=float(d.get("default_velocity", 3.0)),
        joint_vectors=vectors,
        hand_objective=objective,
        arm_scale=float(d.get("arm_scale", 1.0)),
        workspace=_workspace(d.get("workspace"), src),
        source=src,
    )


def load_config(name_or_path: str | Path) -> RobotConfig:
    """A built-in name (`list_configs()`) or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        builtin = CONFIG_DIR / f"{name_or_path}.yaml"
        if not builtin.is_file():
            raise RobotConfigError(
                str(name_or_path), "<name>", f"no built-in robot of that name; built in: {list_configs()}"
            )
        p = builtin
    if not p.is_file():
        raise RobotConfigError(str(p), "<file>", "config file not found")
    try:
        d = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise RobotConfigError(str(p), "<yaml>", f"invalid YAML: {e}") from None
    return config_from_dict(d, source=str(p))
