"""Drawing the projected wrists and fingertips (keypoints_2d) on head images, batched over frames."""

from __future__ import annotations

import numpy as np

# Per side (left, right): wrist and tip colours.
COLOURS = np.array([[[255, 80, 80], [255, 200, 60]], [[80, 160, 255], [90, 255, 160]]], dtype=np.uint8)


def _disc(radius: int) -> np.ndarray:
    r = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    keep = dy**2 + dx**2 <= radius**2
    return np.stack([dy[keep], dx[keep]], -1)  # (K, 2)


def _splat(img: np.ndarray, t: np.ndarray, yx: np.ndarray, colour: np.ndarray) -> None:
    """Set pixels img[t, y, x] (any leading shape) to colour where they are inside the image."""
    T, H, W, _ = img.shape
    y, x = yx[..., 0], yx[..., 1]
    ok = (y >= 0) & (y < H) & (x >= 0) & (x < W)
    img[np.broadcast_to(t, y.shape)[ok], y[ok], x[ok]] = colour


def draw_keypoints(
    frames: np.ndarray, keypoints: np.ndarray, radius: int = 3, segments: int = 24
) -> np.ndarray:
    """frames (T,H,W,3) uint8, keypoints (T,24) (u,v) per side: wrist + 5 tips; NaN = not drawn.

    Wrists are discs of `radius`, tips discs of radius-1, with lines from the wrist to each tip.
    """
    img = np.array(frames, dtype=np.uint8, copy=True)
    T = img.shape[0]
    kp = np.asarray(keypoints, np.float64).reshape(T, 2, 6, 2)
    t = np.arange(T)[:, None, None]
    # lines wrist -> tips: sample points along each segment (T, side, tip, s, 2)
    a = kp[:, :, :1, None, :]
    b = kp[:, :, 1:, None, :]
    w = np.linspace(0, 1, segments)[None, None, None, :, None]
    line = a + (b - a) * w
    for s in range(2):
        pts = line[:, s]
        ok = np.isfinite(pts).all(-1)
        yx = np.where(ok[..., None], np.round(pts[..., ::-1]), -1).astype(np.int64)
        _splat(img, np.arange(T)[:, None, None], yx, COLOURS[s, 1] // 2 + 60)
    for s in range(2):
        for kind, sl, r in ((0, slice(0, 1), radius), (1, slice(1, 6), max(radius - 1, 1))):
            pts = kp[:, s, sl]  # (T, P, 2)
            ok = np.isfinite(pts).all(-1)
            c = np.round(pts[..., ::-1])
            yx = c[:, :, None, :] + _disc(r)[None, None]  # (T, P, K, 2)
            yx = np.where(ok[:, :, None, None], yx, -1).astype(np.int64)
            _splat(img, t, yx, COLOURS[s, kind])
    return img
