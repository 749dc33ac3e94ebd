"""Fixtures for the model tests: the tiny config and a small mixed human/robot batch."""

from __future__ import annotations

import pytest
import torch

from innon.model import Human0, get_config
from innon.space import layout


def make_batch(model: Human0, bsz: int = 3, ncam: int = 2, seed: int = 0, actions: bool = True) -> dict:
    g = torch.Generator().manual_seed(seed)
    cfg = model.cfg
    s = cfg.vision.image_size
    tokens, token_mask = model.tokenize(["pick up the red cup", "pour water", "wave"][:bsz] * (bsz // 3 + 1))
    tokens, token_mask = tokens[:bsz], token_mask[:bsz]
    image_masks = torch.ones(bsz, ncam, dtype=torch.bool)
    if ncam > 1:
        image_masks[1, -1] = False  # a missing camera
    state_mask = torch.ones(bsz, cfg.state_dim, dtype=torch.bool)
    if cfg.state_dim == layout.DIM and bsz > 2:
        for side in layout.SIDES:
            state_mask[2, layout.FINGERTIPS[side]] = False  # a parallel-gripper robot
    batch = {
        "images": torch.rand(bsz, ncam, 3, s, s, generator=g) * 2 - 1,
        "image_masks": image_masks,
        "tokens": tokens,
        "token_mask": token_mask,
        "state": torch.randn(bsz, cfg.state_dim, generator=g),
        "state_mask": state_mask,
        "is_human": torch.tensor([1.0, 0.0, 0.0, 1.0] * bsz)[:bsz],
    }
    if actions:
        h = cfg.action_horizon
        action_mask = state_mask[:, None, :].expand(bsz, h, cfg.action_dim).clone()
        action_mask[0, h - 3 :] = False  # a chunk past the episode's end
        batch["actions"] = torch.randn(bsz, h, cfg.action_dim, generator=g)
        batch["action_mask"] = action_mask
    return batch


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    """Every model test on one torch thread (tests/conftest.py)."""


@pytest.fixture(scope="module")
def tiny() -> Human0:
    torch.manual_seed(0)
    return Human0(get_config("tiny")).eval()


@pytest.fixture()
def batch(tiny) -> dict:
    return make_batch(tiny)
