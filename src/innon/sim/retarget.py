"""One human-centric sequence retargeted to several robots and rendered side by side.

Sources: the built-in example (``example``), a ``.npz`` with ``state`` (T, 59) and ``mask``
(T, 59), or a unified dataset folder (an episode of it). Joint trajectories are saved as a
``.npz`` with, per robot, ``<name>`` (T, nq) and ``<name>.joint_names`` (nq,).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from innon.atomic import atomic_target
from innon.space.keys import OBS_STATE, OBS_STATE_MASK
from innon.space.layout import DIM


class RetargetInputError(ValueError):
    """Bad retargeting input; the message names the file, the episode and the field."""


def example_source(num_frames: int = 90) -> tuple[np.ndarray, np.ndarray]:
    """The built-in human example (`innon.space.example`) as (state (T, 59), mask (T, 59))."""
    from innon.space.example import example_sequence

    s = example_sequence(num_frames)
    vec, mask = s.to_flat()
    return np.asarray(vec, dtype=np.float32), np.asarray(mask, dtype=bool)


def save_source(path: str | Path, state: np.ndarray, mask: np.ndarray, fps: float = 30.0) -> Path:
    """Write a source ``.npz`` (state, mask, fps) atomically."""
    return _atomic_npz(
        path, {"state": np.asarray(state, np.float32), "mask": np.asarray(mask, bool), "fps": fps}
    )


def load_source(
    src: str | Path, episode: int = 0, frames: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(state (T, 59), mask (T, 59)) from ``example``, a ``.npz`` or a unified dataset folder."""
    if str(src) == "example":
        state, mask = example_source(frames or 90)
    else:
        p = Path(src)
        if p.is_dir():
            state, mask = _dataset_episode(p, episode)
        elif p.suffix == ".npz" and p.is_file():
            with np.load(p, allow_pickle=False) as z:
                for key in ("state", "mask"):
                    if key not in z:
                        raise RetargetInputError(f"{p}: field '{key}' missing (has {sorted(z.files)})")
                state, mask = np.asarray(z["state"], np.float64), np.asarray(z["mask"], bool)
        else:
            raise RetargetInputError(f"{p}: not found, or neither a .npz nor a unified dataset folder")
        where = f"{p} (episode {episode})" if p.is_dir() else str(p)
        for name, x in (("state", state), ("mask", mask)):
            if x.ndim != 2 or x.shape[1] != DIM:
                raise RetargetInputError(f"{where}: field '{name}' has shape {x.shape}, expected (T, {DIM})")
        if state.shape != mask.shape:
            raise RetargetInputError(f"{where}: 'state' {state.shape} and 'mask' {mask.shape} differ")
        if state.shape[0] == 0:
            raise RetargetInputError(f"{where}: field 'state' has no frames")
    if frames is not None:
        state, mask = state[:frames], mask[:frames]
    return state, mask


def _dataset_episode(root: Path, episode: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        from innon.datasets.lerobot import LeRobotDataset
    except ImportError as e:  # pragma: no cover - the datasets stage ships the reader
        raise RetargetInputError(f"{root}: reading unified datasets needs innon.datasets ({e})") from e
    ds = LeRobotDataset(root)
    if not 0 <= episode < ds.num_episodes:
        raise RetargetInputError(f"{root}: episode {episode} out of range (0..{ds.num_episodes - 1})")
    f = ds.frames(episode)
    for key in (OBS_STATE, OBS_STATE_MASK):
        if key not in f:
            raise RetargetInputError(f"{root} (episode {episode}): field '{key}' missing")
    return np.asarray(f[OBS_STATE], np.float64), np.asarray(f[OBS_STATE_MASK], bool)


def retarget(robots: Sequence[Any], state: np.ndarray, mask: np.ndarray) -> dict[str, np.ndarray]:
    """Each robot's ``inverse`` on the sequence -> {name: q (T, nq)}."""
    out = {}
    for r in robots:
        q = np.asarray(r.inverse(state, mask, source="human"), dtype=np.float64)
        if q.shape != (state.shape[0], len(r.joint_names)):
            raise RuntimeError(f"robot {r.name}: inverse returned {q.shape}, expected ({state.shape[0]}, nq)")
        out[r.name] = q
    return out


def save_trajectories(
    path: str | Path, robots: Sequence[Any], qs: dict[str, np.ndarray], fps: float = 30.0
) -> Path:
    arrays: dict[str, Any] = {"fps": fps}
    for r in robots:
        arrays[r.name] = qs[r.name].astype(np.float32)
        arrays[f"{r.name}.joint_names"] = np.array(r.joint_names)
    return _atomic_npz(path, arrays)


def load_trajectories(path: str | Path) -> dict[str, tuple[np.ndarray, tuple[str, ...]]]:
    """{robot: (q (T, nq), joint_names)} from a trajectories ``.npz``."""
    out = {}
    with np.load(path, allow_pickle=False) as z:
        for k in z.files:
            if k.endswith(".joint_names"):
                name = k.removesuffix(".joint_names")
                if name not in z:
                    raise RetargetInputError(f"{path}: field '{name}' missing for '{k}'")
                out[name] = (np.asarray(z[name], np.float64), tuple(str(s) for s in z[k]))
    if not out:
        raise RetargetInputError(f"{path}: no trajectories (expected '<robot>' and '<robot>.joint_names')")
    return out


def render_side_by_side(
    robots: Sequence[Any],
    qs: dict[str, np.ndarray],
    path: str | Path,
    width: int = 960,
    height: int = 540,
    fps: float = 30.0,
    progress: bool = True,
    shadows: bool = True,
) -> dict[str, float]:
    """Render ``qs`` on ``robots`` side by side into an mp4; returns timings (s)."""
    import time

    from .render import render_trajectories, write_mp4
    from .scene import SceneConfig, build_scene

    t0 = time.perf_counter()
    scene = build_scene(robots, SceneConfig(offscreen=(width, height), shadows=shadows))
    t1 = time.perf_counter()
    frames = render_trajectories(
        scene, {r.name: qs[r.name] for r in robots}, width, height, progress=progress
    )
    t2 = time.perf_counter()
    write_mp4(path, frames, fps=fps)
    t3 = time.perf_counter()
    n = max(len(frames), 1)
    return {
        "build_s": t1 - t0,
        "render_s_per_frame": (t2 - t1) / n,
        "encode_s": t3 - t2,
        "frames": len(frames),
    }


def _atomic_npz(path: str | Path, arrays: dict[str, Any]) -> Path:
    path = Path(path)
    # a file object: np.savez would append ".npz" to the temporary's name
    with atomic_target(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return path
