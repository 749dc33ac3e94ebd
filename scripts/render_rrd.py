"""Render a frame of an innon .rrd recording as a PNG with matplotlib, from the recording alone.

Not a screenshot of the Rerun viewer (no browser or display here): it reads the .rrd back with
rerun's own reader (`innon.datasets.viewer.read_rrd`) and draws what the viewer's panels hold at
one frame — the head image with its logged 2D keypoints, the 3D scene (frames as axes, fingertips,
wrist -> tip segments, each robot as its link tree composed from the logged joint transforms:
links as lines between joint origins, not the meshes), the time series with their gaps, the
episode text. Used for the figures in docs/VIEWER.md:

    python scripts/render_rrd.py episode.rrd docs/images/rerun_episode.png --frame 8
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np

AXIS_COLOURS = ("#e0413a", "#3aa845", "#3a6fe0")  # x, y, z as the viewer draws them


def _frames(b) -> list[int]:
    return b.column("frame").to_pylist() if "frame" in b.schema.names else [None] * b.num_rows


def latest(batches, col: str, k: int):
    """The value of ``col`` in the latest row at or before frame ``k`` (static rows count as -1)."""
    best, val = None, None
    for b in batches:
        if col not in b.schema.names:
            continue
        for f, v in zip(_frames(b), b.column(col).to_pylist()):
            f = -1 if f is None else f
            if f <= k and v is not None and (best is None or f >= best):
                best, val = f, v
    return val


def series(batches, col: str, n: int) -> np.ndarray:
    """(n,) values of a one-scalar series by frame, NaN where it has none (the gaps)."""
    out = np.full(n, np.nan)
    for b in batches:
        if col in b.schema.names:
            for f, v in zip(_frames(b), b.column(col).to_pylist()):
                if f is not None and f < n and v:
                    out[f] = v[0]
    return out


def pose(tr, quat) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    P = np.eye(4)
    if tr:
        P[:3, 3] = tr[0]
    if quat:
        P[:3, :3] = Rotation.from_quat(quat[0]).as_matrix()
    return P


def robot_links(tables, k: int) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """{robot prefix: [(parent origin, child origin)]} at frame ``k`` from the frame-to-frame
    transforms; frames named ``tf#/...`` (entity frames) count as the world: the recordings put
    no transform on the entities the robots hang from."""
    rel: dict[str, tuple[str, np.ndarray, int]] = {}
    for batches in tables.values():
        for b in batches:
            names = b.schema.names
            if "Transform3D:child_frame" not in names:
                continue
            cols = {c: b.column(c).to_pylist() for c in names if c.startswith("Transform3D:")}
            for r, f in enumerate(_frames(b)):
                f = -1 if f is None else f
                child = cols["Transform3D:child_frame"][r][0]
                if f > k or (child in rel and rel[child][2] > f):
                    continue
                M = pose(cols.get("Transform3D:translation", [None] * (r + 1))[r],
                         cols.get("Transform3D:quaternion", [None] * (r + 1))[r])  # fmt: skip
                rel[child] = (cols["Transform3D:parent_frame"][r][0], M, f)

    def world(frame, depth=0):
        if frame.startswith("tf#") or frame not in rel or depth > 500:
            return np.eye(4)
        parent, M, _ = rel[frame]
        return world(parent, depth + 1) @ M

    out: dict[str, list] = {}
    for child, (parent, _, _) in rel.items():
        if parent.startswith("tf#"):
            continue
        out.setdefault(child.split("/")[0], []).append((world(parent)[:3, 3], world(child)[:3, 3]))
    return out


def draw_scene(ax, tables, k: int, elev: float = 18, azim: float = -125) -> None:
    pts_all = []
    for e, batches in sorted(tables.items()):
        if not e.startswith("/world"):
            continue
        tr = latest(batches, "Transform3D:translation", k)
        if tr and latest(batches, "Transform3D:parent_frame", k) is None:
            L = latest(batches, "TransformAxes3D:axis_length", k)
            if L and L[0] > 0:
                P = pose(tr, latest(batches, "Transform3D:quaternion", k))
                for i in range(3):
                    a, b = P[:3, 3], P[:3, 3] + L[0] * P[:3, i]
                    ax.plot(*zip(a, b), color=AXIS_COLOURS[i], lw=2)
                pts_all.append(P[:3, 3])
            # the frame's path over the whole recording (where it is shown), for context
            if e.endswith("wrist") or e.endswith("head"):
                xyz = np.asarray([v[0] for v in _col_rows(batches, "Transform3D:translation")])
                shown = np.asarray([v[0] > 0 for v in _col_rows(batches, "TransformAxes3D:axis_length")])
                ax.plot(*np.where(shown[:, None], xyz, np.nan).T, color="0.7", lw=0.8)
        p = latest(batches, "Points3D:positions", k)
        if p:
            c = latest(batches, "Points3D:colors", k) or [0x333333FF] * len(p)
            p = np.asarray(p)
            ax.scatter(*p.T, c=[_rgba(x) for x in c], s=12, depthshade=False)
            pts_all += list(p)
        s = latest(batches, "LineStrips3D:strips", k)
        if s:
            for strip in s:
                ax.plot(*np.asarray(strip).T, color="0.35", lw=0.8)
    for _prefix, links in robot_links(tables, k).items():
        for a, b in links:
            ax.plot(*zip(a, b), color="#555c66", lw=1.6)
            pts_all += [a, b]
    pts = np.asarray(pts_all)
    if len(pts):
        lo, hi = pts.min(0), pts.max(0)
        mid, half = (lo + hi) / 2, max((hi - lo).max() / 2, 0.1)
        for set_lim, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid):
            set_lim(m - half, m + half)
        ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.view_init(elev=elev, azim=azim)


def _col_rows(batches, col):
    rows = []
    for b in batches:
        if col in b.schema.names:
            rows += [(f, v) for f, v in zip(_frames(b), b.column(col).to_pylist()) if f is not None]
    return [v for _, v in sorted(rows, key=lambda r: r[0])]


def _rgba(c) -> tuple:
    x = int(c)
    return (((x >> 24) & 255) / 255, ((x >> 16) & 255) / 255, ((x >> 8) & 255) / 255)


def draw_image(ax, tables, k: int) -> None:
    from PIL import Image

    blob = latest(tables["/head/image"], "EncodedImage:blob", k)
    ax.imshow(np.asarray(Image.open(io.BytesIO(bytes(blob[0])))))
    kp = tables.get("/head/image/keypoints")
    if kp:
        p = latest(kp, "Points2D:positions", k) or []
        c = latest(kp, "Points2D:colors", k) or []
        for strip in latest(tables.get("/head/image/fingers", []), "LineStrips2D:strips", k) or []:
            ax.plot(*np.asarray(strip).T, color="w", lw=0.8, alpha=0.8)
        if p:
            ax.scatter(*np.asarray(p).T, c=[_rgba(x) for x in c], s=14, edgecolors="k", linewidths=0.3)
    ax.set_axis_off()


def draw_series(ax, tables, k: int, n: int, entities: list[str]) -> None:
    t = np.arange(n)
    for e in entities:
        if e in tables:
            ax.plot(t, series(tables[e], "Scalars:scalars", n), label=e.split("/", 2)[-1], lw=1.2)
    ax.axvline(k, color="k", lw=0.8, ls="--")
    ax.set_xlabel("frame")
    ax.legend(fontsize=6, ncol=2, loc="upper right")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument(
        "--series", nargs="*", default=None, help="entities to plot (default: grippers + left wrist)"
    )
    ap.add_argument("--elev", type=float, default=18.0, help="3D view elevation (degrees)")
    ap.add_argument("--azim", type=float, default=-125.0, help="3D view azimuth (degrees)")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from innon.datasets.viewer import read_rrd

    tables = read_rrd(a.rrd)
    n = 1 + max((max(_frames(b), key=lambda f: -1 if f is None else f) or 0)
                for bs in tables.values() for b in bs if "frame" in b.schema.names)  # fmt: skip
    k = min(a.frame, n - 1)
    has_image = "/head/image" in tables
    fig = plt.figure(figsize=(13, 7.5), dpi=110)
    gs = fig.add_gridspec(2, 3, height_ratios=[3, 2], width_ratios=[3, 3, 1.6])
    if has_image:
        draw_image(fig.add_subplot(gs[0, 0]), tables, k)
        ax3 = fig.add_subplot(gs[0, 1], projection="3d")
    else:
        ax3 = fig.add_subplot(gs[0, :2], projection="3d")
    draw_scene(ax3, tables, k, a.elev, a.azim)
    default = ["/gripper/left", "/gripper/right", "/state/left_wrist_position/x", "/state/left_wrist_position/y",
               "/state/left_wrist_position/z"]  # fmt: skip
    if not any(e in tables for e in default):  # a retargeting scene: its joint trajectories
        default = sorted(e for e in tables if e.startswith("/joints/"))[:6]
    draw_series(fig.add_subplot(gs[1, :2]), tables, k, n, a.series or default)
    axt = fig.add_subplot(gs[:, 2])
    axt.set_axis_off()
    text = latest(tables.get("/info", []), "TextDocument:text", k)
    body = (text[0] if text else "").replace("**", "").replace("`", "").replace("# ", "")
    axt.text(0, 1, body + f"\n\nframe {k} of {n}", va="top", ha="left", fontsize=8, wrap=True)
    fig.suptitle(f"{a.rrd.name}: rendered from the .rrd contents with matplotlib (not a Rerun viewer screenshot)",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out)
    print(f"wrote {a.out} (frame {k} of {n})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
