"""Image transforms for training and evaluation, in plain torch (torchvision does not work here).

- Evaluation: ``innon.space.images.image_to_model``, the project's one resize-with-pad (keep the
  aspect ratio, antialiased bilinear in 8 bits, black padding centred, as openpi's
  ``resize_with_pad``, in [-1, 1]); the policy server calls the same function (bit-identical
  inputs), the model's own float resize agrees within one 8-bit level.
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

from innon.space.images import canvas_to_model, fit_size, image_to_canvas, image_to_model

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


def resize_uint8(img: np.ndarray, out_h: int, out_w: int) -> np.ndarray:
    """Antialiased bilinear resize of a uint8 (H, W, 3) image, to uint8."""
    x = to_chw_float(img)[None]
    y = F.interpolate(x, size=(out_h, out_w), mode="bilinear", antialias=True, align_corners=False)[0]
    return (y.clamp_(0, 1) * 255).round_().to(torch.uint8).permute(1, 2, 0).numpy()


def augment_affine(
    h: int, w: int, out_h: int, out_w: int, rng: np.random.Generator, cfg: AugmentConfig, geometric: bool
) -> torch.Tensor:
    """The (2, 3) ``affine_grid`` matrix mapping output coords to source coords (normalised, [-1, 1]).

    Composition (output -> source): rotate about the centre, take a crop of ``crop_scale`` of the
    padded canvas at a random offset, then undo the resize-with-pad (canvas -> source image).
    """
    rh, rw = fit_size(h, w, out_h, out_w)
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
    """Decoded uint8 frame -> model input float32 (3, out_h, out_w) in [-1, 1], or without
    augmentation and with ``uint8``, its uint8 canvas (``innon.space.images.image_to_canvas``)
    for the device to scale."""

    out_h: int = 224
    out_w: int = 224
    train: bool = False
    augment: AugmentConfig = AugmentConfig()
    uint8: bool = False

    def __post_init__(self):
        if self.train and self.uint8:
            raise ValueError("augmented images are float: uint8 output needs train=False")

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
        # the server preprocesses with these same functions: bit-identical inputs
        if self.uint8:
            return image_to_canvas(img, self.out_h, self.out_w)
        return image_to_model(img, self.out_h, self.out_w)


# ---------------------------------------------------------------------------------------------
# Batched augmentation (openpi's place for it: the model's preprocessing, on the accelerator).


def is_wrist_camera(key: str) -> bool:
    """Whether a camera key names a wrist camera (pi0 does not crop/rotate those)."""
    return "wrist" in key


@dataclass(frozen=True)
class AugmentParams:
    """Per-image augmentation draws, any leading shape (e.g. (B, ncam)); float32 tensors.

    ``center`` (..., 2): the crop's centre in normalised canvas coords, in ±(1 - crop_scale);
    ``angle`` (...): rotation in radians, in ±max_rotation_deg; ``brightness``, ``contrast``,
    ``saturation`` (...): the jitter factors, in [max(0, 1 - f), 1 + f] — the per-sample
    transform's ranges.
    """

    center: torch.Tensor
    angle: torch.Tensor
    brightness: torch.Tensor
    contrast: torch.Tensor
    saturation: torch.Tensor

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(self.angle.shape)


def _uniform(shape, lo: float, hi: float, generator: torch.Generator | None) -> torch.Tensor:
    return torch.rand(shape, generator=generator, dtype=torch.float64).mul_(hi - lo).add_(lo).float()


def draw_augment_params(
    shape: tuple[int, ...], cfg: AugmentConfig = AugmentConfig(), generator: torch.Generator | None = None
) -> AugmentParams:
    """Independent draws for every image of a batch of ``shape`` (on the CPU: cheap, device-free)."""
    shape = tuple(shape)
    m = 1 - cfg.crop_scale
    return AugmentParams(
        center=_uniform((*shape, 2), -m, m, generator),
        angle=_uniform(shape, -cfg.max_rotation_deg, cfg.max_rotation_deg, generator) * (math.pi / 180),
        brightness=_uniform(shape, max(0.0, 1 - cfg.brightness), 1 + cfg.brightness, generator),
        contrast=_uniform(shape, max(0.0, 1 - cfg.contrast), 1 + cfg.contrast, generator),
        saturation=_uniform(shape, max(0.0, 1 - cfg.saturation), 1 + cfg.saturation, generator),
    )


def augment_params_for(
    seed: int, step: int, positions, ncam: int, cfg: AugmentConfig = AugmentConfig()
) -> AugmentParams:
    """(len(positions), ncam) draws, each sample's from its own generator seeded by (seed, step,
    position in the global batch): the draws of a sample do not depend on which rank or
    micro-batch holds it, nor on what ran before (resume), as the trainer's flow-matching noise."""
    parts = []
    for j in positions:
        g = torch.Generator().manual_seed(
            int(np.random.SeedSequence([seed, step, int(j), 0xA06]).generate_state(1)[0])
        )
        parts.append(draw_augment_params((ncam,), cfg, g))
    return AugmentParams(*(torch.stack([getattr(p, f) for p in parts]) for f in _PARAM_FIELDS))


_PARAM_FIELDS = ("center", "angle", "brightness", "contrast", "saturation")


def augment_batch(
    images: torch.Tensor,
    generator: torch.Generator | None = None,
    cfg: AugmentConfig = AugmentConfig(),
    wrist: torch.Tensor | None = None,
    params: AugmentParams | None = None,
) -> torch.Tensor:
    """pi0's training augmentation of a whole batch: one ``grid_sample`` + one colour matrix.

    ``images``: (B, 3, H, W) or (B, ncam, 3, H, W) in [-1, 1], already resize-with-pad'ed (the
    loader's evaluation output), any device and floating dtype, or its uint8 canvases (scaled
    first, as the model would: the result is then float32). ``wrist``: bool, broadcastable
    to the leading (B[, ncam]) shape (e.g. (ncam,) or (B, ncam)); those images get no
    crop/rotation unless ``cfg.geometric_for_wrist``. ``params`` (from :func:`draw_augment_params`
    or :func:`augment_params_for`) or else fresh draws from ``generator``.

    Order as openpi's ``preprocess_observation`` (augmax): crop to ``crop_scale`` at a random
    offset and resize back, rotate about the centre (zero fill), all as one affine warp of the
    padded canvas; then brightness, saturation and contrast as one 3×3 matrix plus an offset
    (contrast's mean gray is that of the warped image, padding included, as augmax sees it).
    """
    if images.ndim not in (4, 5) or images.shape[-3] != 3:
        raise ValueError(f"expected (B, 3, H, W) or (B, ncam, 3, H, W) images, got {tuple(images.shape)}")
    lead = tuple(images.shape[:-3])
    H, W = images.shape[-2:]
    if params is None:
        params = draw_augment_params(lead, cfg, generator)
    if params.shape != lead:
        raise ValueError(f"augmentation parameters for {params.shape} images, the batch has {lead}")
    images = canvas_to_model(images)
    dev, dt = images.device, images.dtype
    work = dt if dt in (torch.float32, torch.float64) else torch.float32
    n = math.prod(lead)
    a = params.angle.reshape(n).double()
    c = params.center.reshape(n, 2).double()
    s = torch.full((n,), cfg.crop_scale, dtype=torch.float64)
    geometric = torch.ones(lead, dtype=torch.bool)
    if wrist is not None and not cfg.geometric_for_wrist:
        geometric = ~torch.as_tensor(wrist, dtype=torch.bool).cpu().expand(lead)
    g = geometric.reshape(n)
    a, s = torch.where(g, a, 0.0), torch.where(g, s, 1.0)
    c = torch.where(g[:, None], c, 0.0)
    # output -> source normalised coords: s * R (pixel-isotropic: normalised x and y have pixel
    # scales W/2 and H/2) plus the crop's centre; the canvas is the input, so no pad term.
    cos, sin = torch.cos(a), torch.sin(a)
    theta = torch.stack(
        [
            torch.stack([s * cos, -s * sin * (H / W), c[:, 0]], -1),
            torch.stack([s * sin * (W / H), s * cos, c[:, 1]], -1),
        ],
        1,
    )
    # colour: y = A x + k mean(gray(x)), per image (as jitter_params)
    b = params.brightness.reshape(n).double()
    ct = params.contrast.reshape(n).double()
    sat = params.saturation.reshape(n).double()
    gray = torch.as_tensor(_GRAY_NP)
    eye = torch.eye(3, dtype=torch.float64)
    mat = (b * ct)[:, None, None] * (
        sat[:, None, None] * eye + (1 - sat)[:, None, None] * gray[None, None, :]
    )
    k = (1 - ct) * b
    theta, mat, k = (t.to(dev, work) for t in (theta, mat, k))
    gray = gray.to(dev, work)
    # In [0, 2] (x + 1): grid_sample's zero fill is then black, and the colour map is linear in it.
    x = images.reshape(n, 3, H, W).to(work) + 1.0
    # affine_grid as one matmul with a cached base grid (affine_grid rebuilds it: 4x slower on CPU)
    grid = torch.matmul(_base_grid_on(H, W, dev, work), theta.transpose(1, 2)).view(n, H, W, 2)
    x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    gray_mean = torch.einsum("c,nc->n", gray, x.mean((2, 3)))
    # the final -1 folded into the offset: one pass for the matrix, one for the clamp
    off = (k * gray_mean - 1.0)[:, None, None]
    y = torch.baddbmm(off, mat, x.view(n, 3, H * W))
    return y.clamp_(-1.0, 1.0).reshape(images.shape).to(dt)


@lru_cache(maxsize=16)
def _base_grid_on(h: int, w: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    return _base_grid(h, w).to(device, dtype)
