"""Image transforms for training and evaluation, in plain torch (torchvision does not work here).

- Evaluation: resize-with-pad (keep the aspect ratio, bilinear with antialiasing, zero padding
  centred, as openpi's ``resize_with_pad``), then scale to [-1, 1].
- Training adds pi0's augmentation (openpi ``_transforms``/``augmax``): random crop to 95 % and
  resize back, rotation by up to ±5°, for non-wrist cameras; colour jitter (brightness 0.3,
  contrast 0.4, saturation 0.5) for every camera. Crop, rotation, resize and padding are ONE
  affine warp (a single ``grid_sample`` from the decoded frame), so the image is resampled once
  instead of three times; the colour jitter is one 3×3 colour matrix plus an offset, applied to
  the decoded content before the warp (pointwise, so equivalent up to interpolation, except that
  the padding stays black).

Randomness comes from a ``numpy.random.Generator`` the caller seeds (the loader seeds it from
(seed, epoch, sample index)), so augmentation is reproducible and independent across workers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
import torch.nn.functional as F

_GRAY_NP = np.array([0.299, 0.587, 0.114])
_GRAY = torch.tensor(_GRAY_NP, dtype=torch.float32)


@dataclass(frozen=True)
class AugmentConfig:
    """pi0's training augmentation parameters."""

    crop_scale: float = 0.95
    max_rotation_deg: float = 5.0
    brightness: float = 0.3
    contrast: float = 0.4
    saturation: float = 0.5
    geometric_for_wrist: bool = False  # pi0 does not crop/rotate wrist cameras


def to_chw_float(img) -> torch.Tensor:
    """uint8 (H, W, 3) numpy/torch -> float32 (3, H, W) in [0, 1]."""
    t = torch.as_tensor(np.ascontiguousarray(img) if isinstance(img, np.ndarray) else img)
    if t.ndim != 3 or t.shape[-1] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got {tuple(t.shape)}")
    t = t.permute(2, 0, 1)
    return t.float().div_(255.0) if t.dtype == torch.uint8 else t.float()


def _fit(h: int, w: int, out_h: int, out_w: int) -> tuple[int, int]:
    """Size of an (h, w) image resized to fit (out_h, out_w) keeping its aspect ratio."""
    ratio = max(w / out_w, h / out_h)
    return max(1, int(round(h / ratio))), max(1, int(round(w / ratio)))


def content_size(h: int, w: int, out_h: int, out_w: int) -> tuple[int, int]:
    """Size the image content takes inside a resize-with-pad to (out_h, out_w)."""
    return _fit(h, w, out_h, out_w)


def resize_uint8(img: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """Antialiased bilinear resize of a uint8 (H, W, 3) image, to uint8."""
    x = to_chw_float(img)[None]
    y = F.interpolate(x, size=(out_h, out_w), mode="bilinear", antialias=True, align_corners=False)[0]
    return (y.clamp_(0, 1) * 255).round_().to(torch.uint8).permute(1, 2, 0).numpy()


def resize_with_pad(img, out_h: int, out_w: int) -> torch.Tensor:
    """Aspect-preserving resize into (out_h, out_w) with centred zero padding; float (3, h, w) in [0, 1]."""
    x = to_chw_float(img)
    h, w = x.shape[1:]
    rh, rw = _fit(h, w, out_h, out_w)
    if (rh, rw) != (h, w):
        x = F.interpolate(x[None], size=(rh, rw), mode="bilinear", antialias=True, align_corners=False)[0]
    if (rh, rw) == (out_h, out_w):
        return x.clamp_(0.0, 1.0)
    out = torch.zeros(3, out_h, out_w)
    top, left = (out_h - rh) // 2, (out_w - rw) // 2
    out[:, top : top + rh, left : left + rw] = x.clamp_(0.0, 1.0)
    return out


def augment_affine(
    h: int, w: int, out_h: int, out_w: int, rng: np.random.Generator, cfg: AugmentConfig, geometric: bool
) -> torch.Tensor:
    """The (2, 3) ``affine_grid`` matrix mapping output coords to source coords (normalised, [-1, 1]).

    Composition (output -> source): rotate about the centre, take a crop of ``crop_scale`` of the
    padded canvas at a random offset, then undo the resize-with-pad (canvas -> source image).
    """
    rh, rw = _fit(h, w, out_h, out_w)
    # Canvas (padded output) normalised coords -> source normalised coords: scale by canvas/content.
    pad = np.diag([out_w / rw, out_h / rh])
    if geometric:
        s = cfg.crop_scale
        # Random crop position: the crop's centre moves within ±(1 - s) in normalised canvas coords.
        cx, cy = rng.uniform(-(1 - s), 1 - s, 2)
        a = math.radians(rng.uniform(-cfg.max_rotation_deg, cfg.max_rotation_deg))
        # Rotation in pixel-isotropic coords: normalised x and y have different pixel scales.
        sx, sy = out_w / 2, out_h / 2
        rot = np.diag([1 / sx, 1 / sy]) @ np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        rot = rot @ np.diag([sx, sy])
        lin = pad @ (s * np.eye(2)) @ rot
        off = pad @ np.array([cx, cy])
    else:
        lin, off = pad, np.zeros(2)
    return torch.tensor(np.concatenate([lin, off[:, None]], 1), dtype=torch.float32)


def jitter_params(rng: np.random.Generator, cfg: AugmentConfig) -> tuple[np.ndarray, float]:
    """Random brightness/contrast/saturation as ``y = A x + k * mean(gray(x))`` (``A`` 3×3)."""
    b = rng.uniform(max(0.0, 1 - cfg.brightness), 1 + cfg.brightness)
    c = rng.uniform(max(0.0, 1 - cfg.contrast), 1 + cfg.contrast)
    s = rng.uniform(max(0.0, 1 - cfg.saturation), 1 + cfg.saturation)
    # Saturation: y = s x + (1 - s) gray(x); brightness scales; contrast pulls towards the mean gray
    # (the saturation step keeps gray(x), so the mean gray after it is b * mean gray(x)).
    m = b * (s * np.eye(3) + (1 - s) * np.ones((3, 1)) * _GRAY_NP[None])
    return c * m, (1 - c) * b


def color_jitter(x: torch.Tensor, rng: np.random.Generator, cfg: AugmentConfig) -> torch.Tensor:
    """Brightness, saturation and contrast jitter of float (3, H, W) in [0, 1], as one colour matrix."""
    a, k = jitter_params(rng, cfg)
    flat = x.reshape(3, -1)
    gray_mean = float(_GRAY @ flat.mean(1))
    y = torch.mm(torch.from_numpy(a).float(), flat).add_(k * gray_mean)
    return y.clamp_(0.0, 1.0).reshape(x.shape)


@lru_cache(maxsize=8)
def _base_grid(out_h: int, out_w: int) -> torch.Tensor:
    """(out_h * out_w, 3) normalised pixel centres (x, y, 1), as ``affine_grid(align_corners=False)``."""
    xs = (torch.arange(out_w, dtype=torch.float32) * 2 + 1) / out_w - 1
    ys = (torch.arange(out_h, dtype=torch.float32) * 2 + 1) / out_h - 1
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy, torch.ones_like(gx)], -1).reshape(-1, 3)


def _chw_float(img) -> torch.Tensor:
    """uint8 (H, W, 3) -> float32 (3, H, W) in 0..255, one conversion pass (no [0, 1] scaling)."""
    t = torch.as_tensor(np.ascontiguousarray(img) if isinstance(img, np.ndarray) else img)
    if t.ndim != 3 or t.shape[-1] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got {tuple(t.shape)}")
    if t.dtype != torch.uint8:
        return t.permute(2, 0, 1).float().mul(255.0).contiguous()
    out = torch.empty(3, t.shape[0], t.shape[1])
    return out.copy_(t.permute(2, 0, 1))


@dataclass(frozen=True)
class ImageTransform:
    """Decoded uint8 frame -> model input float32 (3, out_h, out_w) in [-1, 1]."""

    out_h: int = 224
    out_w: int = 224
    train: bool = False
    augment: AugmentConfig = AugmentConfig()

    def __call__(self, img, rng: np.random.Generator | None = None, wrist: bool = False) -> torch.Tensor:
        if not self.train:
            return self._evaluate(img)
        if rng is None:
            raise ValueError("training transforms need a random generator")
        # Jitter first, on the (smaller) decoded content: it is pointwise, so it commutes with the
        # warp up to interpolation; only the zero padding stays black instead of jittered. The
        # uint8 -> [0, 2] scaling is folded into the colour matrix and the final -1 comes after the
        # warp (bilinear sampling is linear and pads with 0 -> -1): one pass per step.
        x = _chw_float(img)
        h, w = x.shape[1:]
        a, k = jitter_params(rng, self.augment)
        flat = x.view(3, -1)
        gray_mean = float(_GRAY @ flat.mean(1)) / 255.0
        src = torch.mm(torch.from_numpy(a * (2.0 / 255.0)).float(), flat)
        src = src.add_(2.0 * k * gray_mean).clamp_(0.0, 2.0).view(1, 3, h, w)
        geometric = not wrist or self.augment.geometric_for_wrist
        theta = augment_affine(h, w, self.out_h, self.out_w, rng, self.augment, geometric)
        # affine_grid, from a cached base grid (affine_grid rebuilds it every call: 2x slower).
        grid = (_base_grid(self.out_h, self.out_w) @ theta.T).view(1, self.out_h, self.out_w, 2)
        x = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[0]
        return x.sub_(1.0)

    def _evaluate(self, img) -> torch.Tensor:
        h, w = np.shape(img)[:2]
        rh, rw = _fit(h, w, self.out_h, self.out_w)
        if (rh, rw) != (h, w) or not isinstance(img, np.ndarray) or img.dtype != np.uint8:
            return resize_with_pad(img, self.out_h, self.out_w).mul_(2.0).sub_(1.0)
        # Already at the content size (the decoder resized it): pad and scale in place.
        out = torch.full((3, self.out_h, self.out_w), -1.0)
        top, left = (self.out_h - rh) // 2, (self.out_w - rw) // 2
        view = out[:, top : top + rh, left : left + rw]
        view.copy_(torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1))
        view.mul_(2.0 / 255.0).sub_(1.0)
        return out
