"""Image transforms: resize-with-pad geometry, the fused augmentation warp, colour jitter."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from innon.datasets.transforms import (
    AugmentConfig,
    AugmentParams,
    ImageTransform,
    augment_affine,
    augment_batch,
    augment_params_for,
    color_jitter,
    draw_augment_params,
)
from innon.space.images import (
    canvas_to_model,
    fit_size,
    image_to_canvas,
    image_to_model,
    resize_with_pad,
    stack_canvases,
)


def _smooth(h=240, w=320):
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([xx * 255 // w, yy * 255 // h, np.full_like(xx, 128)], -1).astype(np.uint8)


def _blob(h, w, cy, cx, sigma=4.0):
    yy, xx = np.mgrid[0:h, 0:w]
    g = np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * sigma**2))
    return np.repeat((g * 255).astype(np.uint8)[..., None], 3, -1)


def test_resize_with_pad_keeps_aspect_and_pads_with_black():
    x = image_to_model(np.full((240, 320, 3), 200, np.uint8), 224, 224)
    assert x.shape == (3, 224, 224) and x.dtype == torch.float32
    assert (x[:, :28] == -1).all() and (x[:, 196:] == -1).all()  # 320x240 -> 224x168, centred
    torch.testing.assert_close(x[:, 28:196], torch.full((3, 168, 224), 200 * 2 / 255 - 1))
    tall = image_to_model(np.full((300, 100, 3), 255, np.uint8), 224, 224)
    cols = (tall[0] > 0).any(0).nonzero()
    assert cols.min() >= 74 and cols.max() <= 150  # width 75 centred
    same = image_to_model(_smooth(224, 224), 224, 224)
    torch.testing.assert_close(same, torch.as_tensor(_smooth(224, 224)).permute(2, 0, 1).float() / 127.5 - 1)
    assert fit_size(240, 320, 224, 224) == (168, 224) and fit_size(1, 2048, 32, 32) == (1, 32)


def test_the_uint8_canvas_is_the_model_input_before_its_scaling():
    rng = np.random.default_rng(1)
    for shape in ((240, 320, 3), (300, 100, 3), (2, 224, 224, 3)):
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        c = image_to_canvas(img, 224, 224)
        assert c.dtype == torch.uint8 and c.shape == (*shape[:-3], 3, 224, 224)
        assert torch.equal(canvas_to_model(c), image_to_model(img, 224, 224))
    c = image_to_canvas(np.full((240, 320, 3), 255, np.uint8), 224, 224)
    assert int(c[:, :28].max()) == 0 and int(c[:, 196:].max()) == 0 and int(c[:, 28:196].min()) == 255
    x = canvas_to_model(c)
    assert x[0, 0, 0].item() == -1.0 and x[0, 100, 0].item() == 1.0  # exact at both ends
    assert canvas_to_model(x) is x  # float images pass through
    assert canvas_to_model(c, torch.bfloat16).dtype == torch.bfloat16


def test_canvases_are_channels_last_and_stack_and_scale_to_planar_model_inputs():
    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 256, (240, 320, 3), dtype=np.uint8) for _ in range(3)]
    canvases = [image_to_canvas(f, 224, 224) for f in frames]
    for c in canvases:  # (3, H, W) over (H, W, 3) bytes: the layout the resize kernel writes
        assert c.shape == (3, 224, 224) and c.movedim(0, -1).is_contiguous() and not c.is_contiguous()
    pairs = stack_canvases([stack_canvases(canvases[:2]), stack_canvases(canvases[1:])])
    plain = torch.stack([torch.stack(canvases[:2]), torch.stack(canvases[1:])])
    assert pairs.shape == (2, 2, 3, 224, 224) and torch.equal(pairs, plain)
    assert pairs.movedim(2, -1).is_contiguous()  # stacking kept the layout (no transposing copy)
    x = canvas_to_model(pairs)
    assert x.is_contiguous() and torch.equal(x, canvas_to_model(plain.contiguous()))
    # other layouts (per-sample augmented float images) stack as they are
    flt = [image_to_model(f, 224, 224) for f in frames]
    assert all(f.is_contiguous() for f in flt) and torch.equal(stack_canvases(flt), torch.stack(flt))
    assert stack_canvases(flt).is_contiguous()


def test_resize_is_antialiased_and_the_same_for_single_frames_batches_and_tensors():
    # a one-pixel checkerboard averages to grey when downscaled 3.7x (a plain bilinear resize
    # samples two pixels per output pixel: values up to ±0.95, aliasing)
    board = ((np.indices((128, 128)).sum(0) % 2) * 255).astype(np.uint8)
    img = np.repeat(board[..., None], 3, -1)
    x = image_to_model(img, 37, 37)
    assert x.abs().max() < 0.02
    frames = np.stack([_smooth(), np.tile(img, (2, 3, 1))[:240, :320]])
    one = torch.stack([image_to_model(f, 32, 32) for f in frames])
    torch.testing.assert_close(image_to_model(frames, 32, 32), one, rtol=0, atol=0)
    torch.testing.assert_close(image_to_model(torch.from_numpy(frames), 32, 32), one, rtol=0, atol=0)
    ro = frames.copy()
    ro.flags.writeable = False  # a decoded wire message
    torch.testing.assert_close(image_to_model(ro, 32, 32), one, rtol=0, atol=0)


def _scene(h=240, w=320, seed=0):
    """Camera-like content: gradients, 8-pixel texture, sensor noise (the loader benchmark's)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    texture = rng.normal(0, 1, (h // 8, w // 8)).repeat(8, 0).repeat(8, 1)
    base = 60 + 0.3 * xx + 0.2 * yy + 20 * texture + rng.normal(0, 3, (h, w))
    img = np.stack([base, base * 0.8 + 20, 200 - base * 0.5], -1)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("size", [(224, 224), (32, 32), (448, 448), (224, 160)])
def test_the_8bit_resize_is_within_one_level_of_the_models_float_resize(size):
    # image_to_model resizes in 8 bits; the model's own resize_with_pad (for float images handed
    # to it at another size) in float: they differ by the rounding to 8 bits, at most one level
    img = _scene()
    u8 = image_to_model(img, *size)
    flt = resize_with_pad(image_to_model(img, 240, 320), *size)
    assert u8.shape == flt.shape == (3, *size)
    diff = (u8 - flt).abs()
    assert diff.max() <= 2 / 255 + 1e-6
    assert 0 < diff.mean() < 0.3 * 2 / 255  # ~0.2 levels on average (rounding), not identical
    np.testing.assert_array_equal((u8 == -1).numpy(), (flt == -1).numpy())  # same padding


@pytest.mark.parametrize("shape", [(240, 320), (128, 128), (480, 640), (96, 304)])
def test_the_8bit_resize_is_pillows_bilinear_as_in_openpi(shape):
    from PIL import Image

    img = _scene(*shape, seed=1)
    x = image_to_model(img, 224, 224) if shape != (128, 128) else image_to_model(img, 37, 37)
    out_h, out_w = x.shape[1:]
    rh, rw = fit_size(*shape, out_h, out_w)
    top, left = (out_h - rh) // 2, (out_w - rw) // 2
    got = ((x[:, top : top + rh, left : left + rw] + 1) * 127.5).round().to(torch.uint8)
    assert torch.equal((got.float() * (2 / 255) - 1), x[:, top : top + rh, left : left + rw])  # 8-bit values
    pil = np.asarray(Image.fromarray(img).resize((rw, rh), resample=Image.BILINEAR)).astype(int)
    d = np.abs(got.permute(1, 2, 0).numpy().astype(int) - pil)
    assert d.max() <= 1 and (d > 0).mean() < 0.01  # the same filter, rare ±1 roundings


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


# ------------------------------------------------------------------ batched augmentation

NO_COLOR = AugmentConfig(brightness=0, contrast=0, saturation=0)


def _batch(B=3, ncam=2, h=224, w=224):
    img = ImageTransform(h, w, train=False)(_smooth())
    return img.expand(B, ncam, 3, h, w).clone()


def test_batched_augmentation_is_seeded_and_shape_range_dtype_preserving():
    x = _batch()
    a = augment_batch(x, torch.Generator().manual_seed(0))
    b = augment_batch(x, torch.Generator().manual_seed(0))
    c = augment_batch(x, torch.Generator().manual_seed(1))
    torch.testing.assert_close(a, b)
    assert (a - c).abs().mean() > 0.01
    assert a.shape == x.shape and a.dtype == x.dtype and a.min() >= -1 and a.max() <= 1
    assert (a[0, 0] - a[1, 0]).abs().mean() > 0.01  # independent draws per sample and camera
    assert (a[0, 0] - a[0, 1]).abs().mean() > 0.01
    for dt in (torch.float64, torch.bfloat16):
        y = augment_batch(x.to(dt), torch.Generator().manual_seed(0))
        assert y.dtype == dt
        torch.testing.assert_close(y.float(), a, atol=0.02, rtol=0)
    off = AugmentConfig(crop_scale=1.0, max_rotation_deg=0.0, brightness=0.0, contrast=0.0, saturation=0.0)
    torch.testing.assert_close(augment_batch(x, torch.Generator(), off), x, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="parameters"):
        augment_batch(x, params=draw_augment_params((2, 2)))


def test_batched_augmentation_of_uint8_canvases_is_that_of_their_float_images():
    u8 = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2, 2, 3, 32, 32), dtype=np.uint8))
    a = augment_batch(u8, torch.Generator().manual_seed(0))
    b = augment_batch(canvas_to_model(u8), torch.Generator().manual_seed(0))
    assert a.dtype == torch.float32
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_per_sample_seeding_does_not_depend_on_the_batch():
    full = augment_params_for(5, 7, [0, 1, 2, 3], ncam=2)
    part = augment_params_for(5, 7, [2, 3], ncam=2)
    for f in ("center", "angle", "brightness", "contrast", "saturation"):
        torch.testing.assert_close(getattr(full, f)[2:], getattr(part, f))
    assert not torch.equal(augment_params_for(5, 8, [2, 3], 2).angle, part.angle)


def test_batched_parameters_stay_in_the_per_sample_ranges():
    cfg = AugmentConfig()
    p = draw_augment_params((4000,), cfg, torch.Generator().manual_seed(0))
    m = 1 - cfg.crop_scale
    assert p.center.abs().max() <= m and p.center.abs().max() > 0.9 * m
    deg = p.angle * 180 / np.pi
    assert deg.abs().max() <= 5.0 and deg.abs().max() > 4.9
    for v, f in ((p.brightness, 0.3), (p.contrast, 0.4), (p.saturation, 0.5)):
        assert v.min() >= 1 - f and v.max() <= 1 + f
        assert v.min() < 1 - 0.95 * f and v.max() > 1 + 0.95 * f
    # the same ranges as the per-sample transform's draws
    rng = np.random.default_rng(0)
    ref = np.array([augment_affine(224, 224, 224, 224, rng, cfg, True).numpy()[:, 2] for _ in range(500)])
    assert np.abs(ref).max() <= m and abs(ref.std() - p.center.std().item()) < 0.004


def test_a_known_image_is_cropped_and_rotated_as_the_parameters_say():
    # Channels 0/1 hold each pixel's normalised x/y: after the warp every output pixel holds the
    # source coordinates it sampled, so a least-squares fit recovers the affine map exactly.
    h, w = 160, 224
    xs = (torch.arange(w) * 2 + 1) / w - 1
    ys = (torch.arange(h) * 2 + 1) / h - 1
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    img = torch.stack([gx, gy, torch.zeros_like(gx)])[None, None].repeat(2, 1, 1, 1, 1)
    params = draw_augment_params((2, 1), NO_COLOR, torch.Generator().manual_seed(3))
    params = AugmentParams(
        params.center,
        torch.tensor([[np.radians(4.0)], [np.radians(-3.0)]], dtype=torch.float32),
        params.brightness,
        params.contrast,
        params.saturation,
    )
    out = augment_batch(img, cfg=NO_COLOR, params=params)
    inner = (slice(20, 140), slice(30, 194))
    A = torch.stack([gx[inner].reshape(-1), gy[inner].reshape(-1), torch.ones(120 * 164)], 1).double()
    for b, deg in ((0, 4.0), (1, -3.0)):
        tgt = torch.stack([out[b, 0, 0][inner].reshape(-1), out[b, 0, 1][inner].reshape(-1)], 1).double()
        theta = torch.linalg.lstsq(A, tgt).solution.T.numpy()  # (2, 3): source = lin @ out + off
        np.testing.assert_allclose(theta[:, 2], params.center[b, 0].numpy(), atol=1e-4)
        lin = np.diag([w / 2, h / 2]) @ theta[:, :2] @ np.diag([2 / w, 2 / h])  # pixel-isotropic
        np.testing.assert_allclose(np.linalg.svd(lin, compute_uv=False), 0.95, atol=1e-4)
        assert np.degrees(np.arctan2(lin[1, 0], lin[0, 0])) == pytest.approx(deg, abs=0.02)


def test_batched_wrist_cameras_are_not_warped_and_colour_matches_the_matrix():
    x = _batch(B=2, ncam=2)
    wrist = torch.tensor([False, True])
    y = augment_batch(x, torch.Generator().manual_seed(2), NO_COLOR, wrist=wrist)
    torch.testing.assert_close(y[:, 1], x[:, 1], atol=1e-4, rtol=0)
    assert (y[:, 0] - x[:, 0]).abs().mean() > 0.02
    # pure brightness b (contrast and saturation 1, no warp): y + 1 = b (x + 1), clamped to [0, 2]
    one = torch.ones(2, 2)
    p = AugmentParams(torch.zeros(2, 2, 2), torch.zeros(2, 2), one * 1.2, one, one)
    cfg = AugmentConfig(crop_scale=1.0)
    y = augment_batch(x, cfg=cfg, params=p)
    torch.testing.assert_close(y, ((x + 1) * 1.2).clamp(0, 2) - 1, atol=1e-4, rtol=0)
    # saturation 0: gray (all channels equal)
    p = AugmentParams(torch.zeros(2, 2, 2), torch.zeros(2, 2), one, one, one * 0)
    g = augment_batch(x, cfg=cfg, params=p)
    torch.testing.assert_close(g[:, :, 0], g[:, :, 1], atol=1e-5, rtol=0)
    torch.testing.assert_close(g[:, :, 1], g[:, :, 2], atol=1e-5, rtol=0)
