"""The one image preprocessing of the project: uint8 camera frame -> model input.

openpi's resize-with-pad: keep the aspect ratio, resize the content to fit (out_h, out_w) with
antialiased bilinear filtering, pad centred with black (-1), values in [-1, 1]. The training
loader (evaluation transform), the policy server and the model's own resize all call these
functions, so a frame gives bit-identical model inputs in all three (docs/PIPELINE.md, docs/SERVE.md).

It lives in the space because it is the one stage every other one may import (the model may
import nothing else). torch is imported inside the functions: importing the space stays cheap.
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


def image_to_model(img, out_h: int, out_w: int):
    """uint8 (H, W, 3) or (N, H, W, 3) frame(s), numpy or torch -> float32 (.., 3, out_h, out_w) in [-1, 1].

    The scaling to [-1, 1] comes first (``x * 2/255 - 1``, exact at 0 and 255), then
    :func:`resize_with_pad`; computed where the input lies (the CPU for numpy).
    """
    import torch

    if isinstance(img, np.ndarray):
        # a read-only buffer (a decoded wire message) cannot back a tensor: copy it (small)
        t = torch.from_numpy(np.ascontiguousarray(img) if img.flags.writeable else img.copy())
    else:
        t = torch.as_tensor(img)
    if t.ndim not in (3, 4) or t.shape[-1] != 3:
        raise ValueError(f"expected (H, W, 3) or (N, H, W, 3) images, got {tuple(t.shape)}")
    if t.dtype != torch.uint8:
        raise ValueError(f"expected uint8 images, got {t.dtype}")
    # contiguous (N, 3, H, W): the same memory layout as every other caller's, hence the same kernel.
    # Scaled in the frame's (H, W, 3) layout and moved after: the same values as moving the uint8
    # frame first (elementwise), but a float32 transpose costs a third of torch's uint8 one.
    x = t.to(torch.float32).mul_(2.0 / 255.0).sub_(1.0).movedim(-1, -3).contiguous()
    return resize_with_pad(x, out_h, out_w)
