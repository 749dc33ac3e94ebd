"""Model preparation: vision-tower freezing, LoRA (peft), the optimiser's groups and schedule."""

from __future__ import annotations

import math

import pytest
import torch

from innon.train import Weights, resolve
from innon.train.build import build_model, prepare_model
from innon.train.optim import EMA, build_optimizer, lr_at


def _batch(model, B=2):
    c = model.cfg
    s = c.vision.image_size
    tokens, mask = model.tokenize(["pick up the cube"] * B)
    return {
        "images": torch.rand(B, 1, 3, s, s) * 2 - 1,
        "image_masks": torch.ones(B, 1, dtype=torch.bool),
        "tokens": tokens,
        "token_mask": mask,
        "state": torch.randn(B, 59),
        "state_mask": torch.ones(B, 59, dtype=torch.bool),
        "actions": torch.randn(B, c.action_horizon, 59),
        "action_mask": torch.ones(B, c.action_horizon, 59, dtype=torch.bool),
        "is_human": torch.tensor([True, False][:B]),
    }


def test_freeze_vision_tower():
    r = resolve("demo", ["finetune.freeze_vision=true"])
    m = prepare_model(build_model(r), r)
    assert not any(p.requires_grad for p in m.vision_tower.parameters())
    assert all(p.requires_grad for p in m.action_expert.parameters())
    opt = build_optimizer(m, resolve("demo").optim)
    n_opt = sum(p.numel() for g in opt.param_groups for p in g["params"])
    assert n_opt == sum(p.numel() for p in m.parameters() if p.requires_grad)


def test_lora_trains_adapters_and_new_heads_only():
    pytest.importorskip("peft")
    r = resolve("demo", ["finetune.lora_rank=4"])
    m = prepare_model(build_model(r), r)
    trainable = {n for n, p in m.named_parameters() if p.requires_grad}
    assert any("lora_A" in n for n in trainable)
    assert not any(n.startswith("language_model.") and "lora_" not in n for n in trainable)
    assert any(n.startswith("state_mlp.") for n in trainable) and any(
        n.startswith("discriminator.") for n in trainable
    )
    out = m.compute_loss(_batch(m))
    out["loss"].backward()
    last = f"language_model.layers.{m.cfg.backbone.depth - 1}."
    for n in trainable:
        if "lora_B" in n:
            # the backbone's last o_proj/MLP outputs feed nothing (pi0: only its keys/values are read)
            unused = n.startswith(last) and ".o_proj." in n or n.startswith(last) and ".mlp." in n
            assert (m.get_parameter(n).grad is None) == unused, n


def test_schedule_warmup_then_cosine():
    o = resolve("posttrain").optim
    assert lr_at(0, o, 30_000) == pytest.approx(o.lr / (o.warmup_steps + 1))
    assert lr_at(o.warmup_steps, o, 30_000) == pytest.approx(o.lr)
    mid = (o.warmup_steps + 30_000) // 2
    assert lr_at(mid, o, 30_000) == pytest.approx((o.lr + o.min_lr) / 2, rel=1e-3)
    assert lr_at(30_000, o, 30_000) == pytest.approx(o.min_lr) == lr_at(40_000, o, 30_000)
    assert all(math.isfinite(lr_at(s, o, 30_000)) for s in range(0, 31_000, 997))


def test_ema_tracks_the_weights():
    lin = torch.nn.Linear(3, 2)
    ema = EMA(lin, decay=0.5)
    with torch.no_grad():
        lin.weight.add_(1.0)
    before = ema.state_dict()["weight"].clone()
    ema.update(lin)
    # w + 1 rounds in float32, so compare with an absolute tolerance
    assert torch.allclose(ema.state_dict()["weight"], before + 0.5, atol=1e-6)


def test_pi0_baseline_takes_the_unified_vectors_through_pi0_projections():
    from innon.model import get_config
    from innon.space.layout import DIM
    from innon.train import get_recipe

    cfg = get_recipe("posttrain-pi0").model
    assert cfg.projections == "pi0" and not cfg.discriminator.enabled
    assert cfg.state_dim == cfg.action_dim == DIM  # stock pi0 is 32-wide: these are re-initialised
    # the same recipe at tiny sizes trains on 59-d batches
    r = resolve(
        "posttrain-pi0", ["--model", "pi0-tiny", "--model.state_dim", "59", "--model.action_dim", "59"]
    )
    assert r.weights.source == "pi0"
    model = build_model(r.replace(weights=Weights()))
    assert model.action_out_proj.out_features == DIM
    out = model.compute_loss(_batch(model))
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and torch.equal(out["loss"], out["fm_loss"])  # no discriminator term
    assert get_config("pi0").state_dim == 32
