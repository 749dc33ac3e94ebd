"""Offscreen rendering (set ``MUJOCO_GL=egl`` or ``osmesa`` before importing mujoco) and mp4 output.

Rendering is inherently one frame at a time; everything else (camera poses, decorations) is
computed for all frames first. The renderer is always closed, also on errors.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from contextlib import contextmanager
from pathlib import Path

import mujoco
import numpy as np

from .scene import Scene


@contextmanager
def renderer(model: mujoco.MjModel, width: int, height: int):
    """A `mujoco.Renderer` that is closed on exit; the model's offscreen buffer is grown to fit."""
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), int(width))
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), int(height))
    r = mujoco.Renderer(model, height=int(height), width=int(width))
    try:
        yield r
    finally:
        r.close()


def render_trajectories(
    scene: Scene,
    qs: dict[str, np.ndarray],
    width: int = 640,
    height: int = 360,
    camera: str | None = None,
    before_render: Callable[[mujoco.Renderer, int], None] | None = None,
    progress: bool = False,
) -> np.ndarray:
    """Render robots playing joint trajectories ``qs[name]`` (T, nq) side by side -> (T, H, W, 3) uint8.

    ``before_render(renderer, t)`` may move cameras or add decoration geoms to the scene.
    """
    lengths = {np.asarray(q).shape[0] for q in qs.values()}
    if len(lengths) != 1:
        raise ValueError(f"trajectories have different lengths: { {k: np.shape(v) for k, v in qs.items()} }")
    T = lengths.pop()
    frames = np.empty((T, height, width, 3), dtype=np.uint8)
    cam = camera or scene.figure_camera
    it: Iterable[int] = range(T)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="render", unit="frame")
    with renderer(scene.model, width, height) as r:
        for t in it:
            scene.pose(qs, t)
            r.update_scene(scene.data, camera=cam)
            if before_render is not None:
                before_render(r, t)
            frames[t] = r.render()
    return frames


def write_mp4(path: str | Path, frames: np.ndarray, fps: float = 30.0, crf: int = 23) -> Path:
    """Write (T, H, W, 3) uint8 frames as an h264 mp4 (yuv420p), atomically.

    Odd sizes are padded by one pixel (yuv420p needs even ones). Encoding is the datasets stage's
    `innon.datasets.video.encode_video` (PyAV, temp name then rename), with a 1 s GOP.
    """
    from innon.datasets.video import VideoSpec, encode_video

    path = Path(path)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"{path}: frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    if frames.shape[0] == 0:
        raise ValueError(f"{path}: no frames to write")
    pad_h, pad_w = frames.shape[1] % 2, frames.shape[2] % 2
    if pad_h or pad_w:
        frames = np.pad(frames, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")
    # videos to watch (played in order): a GOP of a second, and deblocking kept
    spec = VideoSpec(gop=max(int(round(fps)), 1), crf=crf, threads=0, fast_decode=False)
    encode_video(path, frames, fps=fps, spec=spec)
    return path


def read_mp4(path: str | Path) -> np.ndarray:
    """Decode an mp4 back to (T, H, W, 3) uint8 frames (for checks and tests)."""
    import av

    with av.open(str(path)) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
