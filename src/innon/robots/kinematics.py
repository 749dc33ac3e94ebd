"""Batched kinematic-tree forward kinematics, numpy and (differentiable) torch.

The tree comes from a Pinocchio model (joint placements, axes, parents). Every joint is a
1-DoF revolute or prismatic joint; its motion is written as constants times elementwise
functions of q,

    J(q) = I + sin(q) K + (1 - cos(q)) K^2 + q D,

with K the axis' cross-product matrix (revolute) and D the axis in the translation column
(prismatic), so one code path serves numpy and torch. Joints are evaluated level by level
(depth in the tree), vectorised over frames and over the joints of a level: the Python loop
runs over the tree's depth, never over frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None

REVOLUTE = {"JointModelRX": (1, 0, 0), "JointModelRY": (0, 1, 0), "JointModelRZ": (0, 0, 1)}
PRISMATIC = {"JointModelPX": (1, 0, 0), "JointModelPY": (0, 1, 0), "JointModelPZ": (0, 0, 1)}


def _skew(a: np.ndarray) -> np.ndarray:
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 2] = -a[2], a[1], -a[0]
    K[1, 0], K[2, 0], K[2, 1] = a[2], -a[1], a[0]
    return K


@dataclass(frozen=True)
class Tree:
    """Joint j (1..nj; 0 is the universe): parent[j], placement[j] (4,4), axis[j], prismatic[j], q index."""

    names: tuple[str, ...]
    parent: np.ndarray
    placement: np.ndarray
    axis: np.ndarray
    prismatic: np.ndarray
    q_index: np.ndarray
    nq: int

    @classmethod
    def from_pinocchio(cls, model, source: str = "") -> Tree:
        nj = model.njoints
        parent = np.zeros(nj, dtype=np.int64)
        placement = np.tile(np.eye(4), (nj, 1, 1))
        axis = np.zeros((nj, 3))
        prism = np.zeros(nj, dtype=bool)
        qidx = np.full(nj, -1, dtype=np.int64)
        for j in range(1, nj):
            jm = model.joints[j]
            kind = jm.shortname()
            if kind in REVOLUTE:
                a = REVOLUTE[kind]
            elif kind in PRISMATIC:
                a, prism[j] = PRISMATIC[kind], True
            elif kind in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
                a = jm.extract().axis
                prism[j] = kind == "JointModelPrismaticUnaligned"
            else:
                raise ValueError(
                    f"{source}: joint '{model.names[j]}' is a {kind}; only 1-DoF revolute/prismatic joints "
                    "are supported (continuous joints and floating bases are not)"
                )
            axis[j] = np.asarray(a, dtype=np.float64)
            parent[j] = model.parents[j]
            placement[j] = model.jointPlacements[j].homogeneous
            qidx[j] = jm.idx_q
        return cls(tuple(model.names), parent, placement, axis, prism, qidx, model.nq)

    def ancestors(self, joint: int, root: int = 0) -> list[int]:
        """Joints from just below ``root`` down to ``joint`` (inclusive); error if root is not above it."""
        path = []
        j = joint
        while j != root:
            if j == 0:
                raise ValueError(f"joint '{self.names[root]}' is not an ancestor of '{self.names[joint]}'")
            path.append(j)
            j = int(self.parent[j])
        return path[::-1]


class Plan:
    """FK of selected frames relative to a root joint's frame, for q (T, nq) numpy or torch.

    frames: list of (parent joint, placement (4, 4)) — a placement may carry a tip offset or a
    canonical-frame correction. ``jac_joints`` lists joints whose world poses are returned too
    (for Jacobians).
    """

    def __init__(
        self, tree: Tree, frames: list[tuple[int, np.ndarray]], root: int = 0, jac_joints=(), model=None
    ):
        need: set[int] = set()
        for j, _ in frames:
            need.update(tree.ancestors(j, root))
        for j in jac_joints:
            need.update(tree.ancestors(j, root))
        depth = {root: -1}

        def d(j):
            if j not in depth:
                depth[j] = d(int(tree.parent[j])) + 1
            return depth[j]

        for j in need:
            d(j)
        nlev = max((depth[j] for j in need), default=-1) + 1
        self.levels = []
        self.where: dict[int, tuple[int, int]] = {root: (-1, 0)}
        for lev in range(nlev):
            js = sorted(j for j in need if depth[j] == lev)
            for i, j in enumerate(js):
                self.where[j] = (lev, i)
            par = np.array([self.where[int(tree.parent[j])][1] for j in js], dtype=np.int64)
            ax = tree.axis[js]
            prism = tree.prismatic[js]
            K4 = np.zeros((len(js), 4, 4))
            D4 = np.zeros((len(js), 4, 4))
            for i in range(len(js)):
                if prism[i]:
                    D4[i, :3, 3] = ax[i]
                else:
                    K4[i, :3, :3] = _skew(ax[i])
            P = tree.placement[js]
            # P @ J(q) = [1, sin q, 1 - cos q, q] . [P, PK, PK^2, PD]: one small contraction per level
            C = np.stack([P, P @ K4, P @ K4 @ K4, P @ D4], 1).reshape(len(js), 4, 16)
            prev_n = len(self.levels[-1]["joints"]) if self.levels else 1
            same = len(par) == prev_n and bool((par == np.arange(len(par))).all())
            self.levels.append({"joints": js, "q": tree.q_index[js], "parent": None if same else par, "C": C})
        self.frames = [(self.where[j], np.asarray(P, dtype=np.float64)) for j, P in frames]
        # frames grouped by the level of their joint: one product per group, then back in order
        groups: dict[int, list[int]] = {}
        for f, ((lev, _), _) in enumerate(self.frames):
            groups.setdefault(lev, []).append(f)
        self.frame_groups = [
            (lev, np.array([self.frames[f][0][1] for f in fs]), np.stack([self.frames[f][1] for f in fs]))
            for lev, fs in groups.items()
        ]
        order = np.concatenate([np.array(fs) for fs in groups.values()]) if groups else np.zeros(0, int)
        self.frame_order = np.argsort(order)
        self.jac_joints = list(jac_joints)
        self._torch_cache: dict = {}
        self.root = root
        self._frames_joint = [(int(j), np.asarray(P, dtype=np.float64)) for j, P in frames]
        # few frames (deployment: one frame at a time): Pinocchio's C++ per frame beats numpy's
        # per-call overhead; same tree, same numbers (tested against the batched path)
        self._model = model
        self._data = model.createData() if model is not None else None

    def _consts(self, like):
        if torch is not None and isinstance(like, torch.Tensor):
            key = (like.dtype, like.device)
            if key not in self._torch_cache:

                def cv(a):
                    return torch.as_tensor(a, dtype=like.dtype, device=like.device)

                levels = [{**L, "C": cv(L["C"])} for L in self.levels]
                groups = [(lev, i, cv(P)) for lev, i, P in self.frame_groups]
                self._torch_cache[key] = (levels, groups, cv(np.eye(4)))
            return self._torch_cache[key]
        return self.levels, self.frame_groups, np.eye(4)

    SMALL = 4

    def _run_pinocchio(self, q):
        import pinocchio as pin

        m, d = self._model, self._data
        T = q.shape[0]
        fr = np.empty((T, len(self._frames_joint), 4, 4))
        jst = np.empty((T, len(self.jac_joints), 4, 4))
        for t in range(T):
            pin.forwardKinematics(m, d, q[t])
            oMi = d.oMi
            rinv = oMi[self.root].inverse() if self.root else None
            for f, (j, P) in enumerate(self._frames_joint):
                M = oMi[j] if rinv is None else rinv * oMi[j]
                fr[t, f] = M.homogeneous @ P
            for k, j in enumerate(self.jac_joints):
                jst[t, k] = (oMi[j] if rinv is None else rinv * oMi[j]).homogeneous
        return fr, jst

    def run(self, q, batched: bool | None = None):
        """-> (frame poses (T, F, 4, 4), joint poses of jac_joints: numpy (T, K, 4, 4) / torch list of (T, 4, 4))."""
        is_t = torch is not None and isinstance(q, torch.Tensor)
        if (
            not is_t
            and self._model is not None
            and (q.shape[0] <= self.SMALL if batched is None else not batched)
        ):
            return self._run_pinocchio(np.asarray(q, dtype=np.float64))
        levels, groups, eye = self._consts(q)
        T = q.shape[0]
        root = eye.expand(T, 1, 4, 4) if is_t else np.broadcast_to(eye, (T, 1, 4, 4))
        world = [root]
        prev = root
        for lev, L in enumerate(levels):
            th = q[:, L["q"]]
            n = th.shape[1]
            if is_t:
                coef = torch.stack([torch.ones_like(th), torch.sin(th), 1 - torch.cos(th), th], -1)
                local = torch.einsum("tnk,nkj->tnj", coef, L["C"]).reshape(T, n, 4, 4)
            else:
                coef = np.stack([np.ones_like(th), np.sin(th), 1 - np.cos(th), th], -1)
                if T * n > 512:  # a BLAS contraction pays off for many frames; matmul is cheaper for few
                    local = np.einsum("tnk,nkj->tnj", coef, L["C"], optimize=True)
                else:
                    local = (coef[:, :, None, :] @ L["C"])[:, :, 0]
                local = local.reshape(T, n, 4, 4)
            # the first level hangs on the root (identity): no product needed
            if lev > 0:
                local = (prev if L["parent"] is None else prev[:, L["parent"]]) @ local
            prev = local
            world.append(prev)
        out = [world[lev + 1][:, i] @ P for lev, i, P in groups]
        if is_t:
            fr = torch.cat(out, 1)[:, torch.as_tensor(self.frame_order)] if out else None
        else:
            fr = np.concatenate(out, 1)[:, self.frame_order] if out else None
        js = []
        for j in self.jac_joints:
            lev, i = self.where[j]
            js.append(world[lev + 1][:, i])
        if not is_t:
            js = np.stack(js, 1) if js else np.zeros((T, 0, 4, 4))
        return fr, js


def joint_axes(js, axes):
    """World axes and origins of joints for Jacobians: joint poses js (N, K, 4, 4) from `Plan.run`,
    axes (K, 3) in the joints' frames -> axes (N, K, 3), origins (N, K, 3)."""
    a = (js[..., :3, :3] @ axes[..., None])[..., 0]
    return a, js[..., :3, 3]


def cross(a, b):
    """Cross product over the last axis, broadcast (faster than np.cross on small stacks)."""
    a, b = np.broadcast_arrays(a, b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(a.shape)
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out
