"""Foundation demo: the built-in human sequence in the unified space, saved and plotted."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from innon.atomic import atomic_target
from innon.space import layout
from innon.space.example import example_sequence


def write_example(out: Path, num_frames: int = 90) -> Path:
    """Write the built-in sequence as `<out>/example_human.npz` (state, mask, timestamps)."""
    out.mkdir(parents=True, exist_ok=True)
    state = example_sequence(num_frames)
    vec, mask = state.to_flat()
    path = out / "example_human.npz"
    with atomic_target(path) as tmp, open(tmp, "wb") as f:  # a file object: savez adds no suffix
        np.savez(f, state=vec.astype(np.float32), mask=mask, timestamps=np.arange(num_frames) / 30.0)
    return path


def plot_sequence(npz: Path, png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from innon.space import HumanCentricState

    data = np.load(npz)
    s = HumanCentricState.from_flat(data["state"].astype(np.float64), data["mask"])
    t = data["timestamps"]
    wrists_W = s.wrists_in_world()
    tips_W = s.fingertips_in_world()
    fig = plt.figure(figsize=(13, 4.5))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*s.head[:, :3, 3].T, "k-", label="head")
    for i, (side, c) in enumerate(zip(layout.SIDES, ("tab:blue", "tab:red"))):
        ax.plot(*wrists_W[:, i, :3, 3].T, "-", color=c, label=f"{side} wrist")
        for k in (0, len(t) // 2, len(t) - 1):
            pts = tips_W[k, i]
            w = wrists_W[k, i, :3, 3]
            for p in pts:
                ax.plot(*np.stack([w, p]).T, "-", color=c, alpha=0.5, lw=0.8)
    for k in (0, len(t) // 2, len(t) - 1):  # head forward axis
        o, x = s.head[k, :3, 3], s.head[k, :3, 0] * 0.15
        ax.quiver(*o, *x, color="k", lw=1)
    ax.set_title("episode world W (m)")
    ax.legend(fontsize=7)
    ax2 = fig.add_subplot(1, 3, 2)
    for i, side in enumerate(layout.SIDES):
        ax2.plot(t, s.wrists[:, i, :3, 3], label=[f"{side} {a}" for a in "xyz"])
    ax2.set_title("wrists in head frame H (m)")
    ax2.set_xlabel("s")
    ax2.legend(fontsize=6, ncol=2)
    ax3 = fig.add_subplot(1, 3, 3)
    ax3.plot(t, s.gripper, label=[f"{side} gripper" for side in layout.SIDES])
    ax3.set_title("gripper distance (m)")
    ax3.set_xlabel("s")
    ax3.legend(fontsize=7)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png
