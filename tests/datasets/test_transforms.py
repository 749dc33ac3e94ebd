"""Image transforms: resize-with-pad geometry, the fused augmentation warp, colour jitter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from innon.datasets.transforms import (
    AugmentConfig,
    ImageTransform,
    augment_affine,
    color_jitter,
    resize_with_pad,
)


def _smooth(h=240, w=320):
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([xx * 255 // w, yy * 255 // h, np.full_like(xx, 128)], -1).astype(np.uint8)


def _blob(h, w, cy, cx, sigma=4.0):
    yy, xx = np.mgrid[0:h, 0:w]
    g = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sigma**2))
    return np.repeat((g * 255).astype(np.uint8)[..., None], 3, -1)


def test_resize_with_pad_keeps_aspect_and_pads_with_zeros():
    x = resize_with_pad(np.full((240, 320, 3), 200, np.uint8), 224, 224)
    assert x.shape == (3, 224, 224)
    assert (x[:, :28] == 0).all() and (x[:, 196:] == 0).all()  # 320x240 -> 224x168, centred
    torch.testing.assert_close(x[:, 28:196], torch.full((3, 168, 224), 200 / 255))
    tall = resize_with_pad(np.full((300, 100, 3), 255, np.uint8), 224, 224)
    cols = (tall[0] > 0.5).any(0).nonzero()
    assert cols.min() >= 74 and cols.max() <= 150  # width 75 centred
    same = resize_with_pad(_smooth(224, 224), 224, 224)
    torch.testing.assert_close(same, torch.as_tensor(_smooth(224, 224)).permute(2, 0, 1).float() / 255)


def test_evaluation_transform_is_deterministic_in_minus_one_to_one():
    t = ImageTransform(224, 224, train=False)
    a, b = t(_smooth()), t(_smooth())
    torch.testing.assert_close(a, b)
    assert a.min() >= -1 and a.max() <= 1 and a.dtype == torch.float32
    assert (a[:, :28] == -1).all()


def test_training_without_augmentation_matches_evaluation():
    off = AugmentConfig(crop_scale=1.0, max_rotation_deg=0.0, brightness=0.0, contrast=0.0, saturation=0.0)
    tr = ImageTransform(224, 224, train=True, augment=off)
    ev = ImageTransform(224, 224, train=False)
    img = _smooth()
    diff = (tr(img, np.random.default_rng(0)) - ev(img))[:, 30:194]
    assert diff.abs().mean() < 0.01  # one bilinear warp vs antialiased resize, on a smooth image


def test_fused_warp_moves_content_as_crop_and_rotation_predict():
    cfg = AugmentConfig(crop_scale=0.95, max_rotation_deg=5.0)
    rng = np.random.default_rng(4)
    rng.uniform(size=3)  # the transform draws the colour jitter first
    theta = augment_affine(240, 320, 224, 224, rng, cfg, geometric=True).numpy()
    # The output centre samples the source at theta[:, 2] (normalised): put a blob there.
    sx, sy = theta[:, 2]
    cx, cy = (sx + 1) / 2 * 320 - 0.5, (sy + 1) / 2 * 240 - 0.5
    img = _blob(240, 320, cy, cx)
    t = ImageTransform(224, 224, train=True, augment=AugmentConfig(brightness=0, contrast=0, saturation=0))
    out = t(img, np.random.default_rng(4))[0]
    peak = np.unravel_index(int(out.argmax()), out.shape)
    assert abs(peak[0] - 111.5) <= 1.5 and abs(peak[1] - 111.5) <= 1.5
    # The linear part: scale 0.95 of the padded canvas, rotation within ±5°, aspect handled.
    m = np.diag([1.0, 168 / 224]) @ theta[:, :2]  # undo the pad's vertical stretch: 0.95 · R(angle)
    np.testing.assert_allclose(np.linalg.svd(m, compute_uv=False), 0.95, atol=1e-6)
    angle = np.degrees(np.arctan2(m[1, 0], m[0, 0]))
    assert abs(angle) <= 5.0 + 1e-6


def test_wrist_cameras_get_no_geometric_augmentation():
    t = ImageTransform(224, 224, train=True, augment=AugmentConfig(brightness=0, contrast=0, saturation=0))
    img = _smooth()
    ev = ImageTransform(224, 224, train=False)(img)
    wrist = t(img, np.random.default_rng(1), wrist=True)
    head = t(img, np.random.default_rng(1), wrist=False)
    assert (wrist - ev)[:, 30:194].abs().mean() < 0.01
    assert (head - ev)[:, 30:194].abs().mean() > 0.02


def test_color_jitter_identity_ranges_and_grayscale():
    x = torch.as_tensor(_smooth()).permute(2, 0, 1).float() / 255
    none = AugmentConfig(brightness=0, contrast=0, saturation=0)
    torch.testing.assert_close(color_jitter(x.clone(), np.random.default_rng(0), none), x)
    rng = np.random.default_rng(1)
    for _ in range(20):
        y = color_jitter(x.clone(), rng, AugmentConfig())
        assert y.min() >= 0 and y.max() <= 1

    # Saturation factor 0 gives a gray image (all channels equal).
    class Zero:
        def uniform(self, lo, hi):
            return 1.0 if lo > 0.5 else 0.0

    g = color_jitter(x.clone(), Zero(), AugmentConfig(brightness=0, contrast=0, saturation=1.0))
    torch.testing.assert_close(g[0], g[1])
    torch.testing.assert_close(g[1], g[2])


def test_training_transform_needs_a_generator():
    with pytest.raises(ValueError, match="random generator"):
        ImageTransform(train=True)(_smooth())
