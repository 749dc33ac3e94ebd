"""The one image preprocessing of the project: uint8 camera frame -> model input.

openpi's resize-with-pad: keep the aspect ratio, resize the content to fit (out_h, out_w) with
antialiased bilinear filtering, pad centred with black (-1), values in [-1, 1].

- :func:`image_to_model` (uint8 frames) is :func:`image_to_canvas` (the 8-bit resize-with-pad,
  uint8) then :func:`canvas_to_model` (the scaling to [-1, 1]). The training loader (evaluation
  transform and batch-augmentation mode: the canvas, scaled by the model on its device), the
  policy server and the evaluation runtime (through the server) all go through them, so a frame
  gives them bit-identical model inputs. It resizes in 8 bits with torch's uint8 kernel: the
  filter of Pillow's ``BILINEAR`` resize, openpi's own (the same values but for rare ±1
  roundings, ``tests/datasets/test_transforms.py``), 4-5x faster than the float kernel.
- :func:`resize_with_pad` (float images, any device): the model's own resize, for images handed
  to it at another size (the loader and the server never do). Against :func:`image_to_model` of
  the same frame it differs only by the 8-bit rounding of the latter: at most one level (2/255).

See docs/PIPELINE.md and docs/SERVE.md. It lives in the space because it is the one stage every
other one may import (the model may import nothing else). torch is imported inside the
functions: importing the space stays cheap.
"""

from __future__ import annotations

import numpy as np


def fit_size(h: int, w: int, out_h: int, out_w: int) -> tuple[int, int]:
    """Size (rh, rw) of an (h, w) image resized to fit (out_h, out_w) keeping its aspect ratio.

    Rounded (not floored, so 240x320 into 224x224 is exactly 168x224) and at least one pixel (a
    1x2048 image must not become 0 pixels high).
    """
    if min(h, w, out_h, out_w) < 1:
        raise ValueError(f"image sizes must be positive, got {h}x{w} into {out_h}x{out_w}")
    ratio = max(w / out_w, h / out_h)
    return max(1, min(out_h, int(round(h / ratio)))), max(1, min(out_w, int(round(w / ratio))))


def resize_with_pad(images, out_h: int, out_w: int):
    """float (..., 3, h, w) in [-1, 1] -> (..., 3, out_h, out_w), aspect kept, padded with -1.

    Any leading shape, any device and floating dtype; an image already of the output size is
    returned as it is.
    """
    import torch
    import torch.nn.functional as F

    if images.ndim < 3 or images.shape[-3] != 3:
        raise ValueError(f"expected (..., 3, H, W) images, got {tuple(images.shape)}")
    h, w = images.shape[-2:]
    if (h, w) == (out_h, out_w):
        return images
    lead = images.shape[:-3]
    x = images.reshape(-1, 3, h, w)
    rh, rw = fit_size(h, w, out_h, out_w)
    if (rh, rw) != (h, w):
        # antialias: a downscale averages (as the area filter would) instead of skipping pixels
        x = F.interpolate(x, size=(rh, rw), mode="bilinear", antialias=True, align_corners=False)
        x = x.clamp_(-1.0, 1.0)
    if (rh, rw) != (out_h, out_w):
        top, left = (out_h - rh) // 2, (out_w - rw) // 2
        out = torch.full((x.shape[0], 3, out_h, out_w), -1.0, dtype=x.dtype, device=x.device)
        out[:, :, top : top + rh, left : left + rw] = x
        x = out
    return x.reshape(*lead, 3, out_h, out_w)


def image_to_canvas(img, out_h: int, out_w: int):
    """uint8 (H, W, 3) or (N, H, W, 3) frame(s), numpy or torch -> uint8 (.., 3, out_h, out_w) canvas.

    The model input before its scaling to [-1, 1] (:func:`canvas_to_model`): the content resized
    in 8 bits (torch's uint8 antialiased bilinear kernel, the filter of Pillow's ``BILINEAR`` as in
    openpi's ``resize_with_pad``) in the centre of a black (0) canvas; a frame already of the
    output size is only copied. The training loader hands these to the device (a quarter of the
    float bytes) and the model scales them there. It runs on the CPU whatever the input's device
    (the result goes back there), so the bits do not depend on where it runs.

    The canvas is channels-last in memory (``torch.channels_last``: a (3, H, W) view of (H, W, 3)
    bytes), the layout the resize kernel writes: turning it planar costs a transposing copy
    (~45 us per 224x224 frame on one core, a sixth of the loader's image work), which
    :func:`canvas_to_model` does instead on the batch, on its device. Stack canvases with
    :func:`stack_canvases` to keep the layout.
    """
    import torch
    import torch.nn.functional as F

    if isinstance(img, np.ndarray):
        # a read-only buffer (a decoded wire message) cannot back a tensor: copy it (small)
        t = torch.from_numpy(np.ascontiguousarray(img) if img.flags.writeable else img.copy())
        device = None
    else:
        t = torch.as_tensor(img)
        device = t.device
        t = t.cpu()
    if t.ndim not in (3, 4) or t.shape[-1] != 3:
        raise ValueError(f"expected (H, W, 3) or (N, H, W, 3) images, got {tuple(t.shape)}")
    if t.dtype != torch.uint8:
        raise ValueError(f"expected uint8 images, got {t.dtype}")
    lead, (h, w) = t.shape[:-3], t.shape[-3:-1]
    # (N, 3, H, W) as a channels-last view of the (H, W, 3) frames: no copy, and the layout the
    # uint8 kernel's vectorised path reads (and writes)
    x = t.contiguous().reshape(-1, h, w, 3).permute(0, 3, 1, 2)
    rh, rw = fit_size(h, w, out_h, out_w)
    if (rh, rw) != (h, w):
        x = F.interpolate(x, size=(rh, rw), mode="bilinear", antialias=True, align_corners=False)
    # assembled in numpy (half the per-call overhead of torch indexing, ~10 us a frame)
    hwc = np.empty((x.shape[0], out_h, out_w, 3), np.uint8)
    top, left = (out_h - rh) // 2, (out_w - rw) // 2
    # only the padding bands are filled: no extra pass over the whole canvas
    if rh < out_h:
        hwc[:, :top] = 0
        hwc[:, top + rh :] = 0
    if rw < out_w:
        hwc[:, top : top + rh, :left] = 0
        hwc[:, top : top + rh, left + rw :] = 0
    hwc[:, top : top + rh, left : left + rw] = x.permute(0, 2, 3, 1).numpy()  # same layout: a plain copy
    out = torch.from_numpy(hwc.reshape(*lead, out_h, out_w, 3)).movedim(-1, -3)
    return out if device is None or device.type == "cpu" else out.to(device)


def stack_canvases(canvases):
    """``torch.stack`` of (.., 3, H, W) images that keeps channels-last canvases channels-last.

    A plain stack writes its result planar, transposing every canvas on the way (~70 us per
    224x224 frame); stacking their (.., H, W, 3) views is a plain copy. Images of any other
    layout are stacked as they are. Same shape and values either way.
    """
    import torch

    hwc = [c.movedim(-3, -1) for c in canvases]
    if hwc and all(v.is_contiguous() for v in hwc):
        return torch.stack(hwc).movedim(-1, -3)
    return torch.stack(list(canvases))


def canvas_to_model(x, dtype=None):
    """uint8 canvas(es) (.., 3, H, W), any device -> model input in [-1, 1] (``x * 2/255 - 1``,
    exact at 0 and 255), in float32 then ``dtype``; float images are returned as they are.

    Two separate float32 operations (two kernels: no fused multiply-add), each exactly rounded,
    so the loader's float images and the device's scaling of its uint8 ones are bit-identical.
    """
    import torch

    if x.dtype == torch.uint8:
        # planar (the model's layout) in uint8 first: a channels-last canvas is a quarter of the
        # bytes to transpose there than in float
        x = x.contiguous().to(torch.float32).mul_(2.0 / 255.0).sub_(1.0)
    return x if dtype is None else x.to(dtype)


def image_to_model(img, out_h: int, out_w: int):
    """uint8 (H, W, 3) or (N, H, W, 3) frame(s), numpy or torch -> float32 (.., 3, out_h, out_w) in [-1, 1].

    :func:`image_to_canvas` then :func:`canvas_to_model`. Cost for 240x320 -> 224x224, one thread:
    0.25-0.35 ms (the float path, scaling then :func:`resize_with_pad`, was 1.9-2.0 ms, measured
    the same way).
    """
    return canvas_to_model(image_to_canvas(img, out_h, out_w))
