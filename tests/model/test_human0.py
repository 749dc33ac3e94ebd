"""Human0's forward pass: attention structure, caching, losses, masks, discriminator, overfitting."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from innon.model import Human0, get_config, make_attention_mask, sincos_time_embedding
from innon.model.discriminator import embodiment_loss, grl_coefficient

from .conftest import make_batch


def _prefix_suffix(model, batch, seed=0):
    g = torch.Generator().manual_seed(seed)
    prefix, pad, _, _ = model.embed_prefix(batch)
    state = model.embed_state(batch["state"], batch["state_mask"])
    bsz, h = prefix.shape[0], model.cfg.action_horizon
    x = torch.randn(bsz, h, model.cfg.action_dim, generator=g)
    t = torch.rand(bsz, generator=g)
    return prefix, pad, state, x, t


def test_attention_mask_structure(tiny):
    h = tiny.cfg.action_horizon
    prefix_pad = torch.tensor([[True, True, False, True]])
    m = tiny.attention_mask(prefix_pad)[0]
    lp = 4
    st, act = lp, slice(lp + 1, lp + 1 + h)
    valid = [0, 1, 3]
    # bidirectional prefix over valid tokens, padded token invisible to all
    assert m[valid][:, valid].all()
    assert not m[:, 2].any()
    # prefix never sees the suffix
    assert not m[:lp, lp:].any()
    # state token: the prefix and itself, no action
    assert m[st, valid].all() and m[st, st] and not m[st, act].any()
    # action tokens: everything before them and each other
    assert m[act][:, valid].all() and m[act, st].all() and m[act, act].all()
    # big_vision semantics on a causal example
    causal = make_attention_mask(torch.ones(1, 3, dtype=torch.bool), torch.ones(1, 3, dtype=torch.bool))[0]
    assert torch.equal(causal, torch.tril(torch.ones(3, 3, dtype=torch.bool)))


def test_time_embedding_periods():
    t = torch.tensor([0.0, 0.5])
    emb = sincos_time_embedding(t, 8, 4e-3, 4.0)
    assert emb.shape == (2, 8)
    assert torch.allclose(emb[0], torch.tensor([0.0] * 4 + [1.0] * 4, dtype=emb.dtype))
    # slowest component has period 4.0: sin(2*pi*0.5/4)
    assert emb[1, 3].item() == pytest.approx(torch.sin(torch.tensor(torch.pi / 4)).item(), abs=1e-6)


@torch.no_grad()
def test_suffix_change_leaves_prefix_outputs_unchanged(tiny, batch):
    prefix, pad, state, x, t = _prefix_suffix(tiny, batch)
    s1 = tiny.embed_suffix(state, x, t)
    s2 = tiny.embed_suffix(state + 1.0, torch.randn_like(x), 1 - t)
    full = tiny.attention_mask(pad)
    h = tiny.cfg.action_horizon
    pos = torch.cumsum(torch.cat([pad, pad.new_ones(pad.shape[0], 1 + h)], 1), 1) - 1
    p1, o1 = tiny.transformer(prefix, s1, full, pos)
    p2, o2 = tiny.transformer(prefix, s2, full, pos)
    p0, _ = tiny.transformer(
        prefix, None, make_attention_mask(pad, torch.zeros_like(pad)), torch.cumsum(pad, 1) - 1
    )
    valid = pad[..., None]
    assert torch.equal(p1 * valid, p2 * valid)
    torch.testing.assert_close(p1 * valid, p0 * valid, rtol=0, atol=1e-5)
    assert not torch.allclose(o1, o2)
    # the state token does not see the action tokens
    s3 = tiny.embed_suffix(state, torch.randn_like(x), 1 - t)
    _, o3 = tiny.transformer(prefix, s3, full, pos)
    torch.testing.assert_close(o1[:, 0], o3[:, 0], rtol=0, atol=1e-5)


@torch.no_grad()
@pytest.mark.parametrize("ncam", [1, 3])
def test_cached_sampling_equals_uncached(tiny, ncam):
    b = make_batch(tiny, ncam=ncam, actions=False)
    noise = torch.randn(
        3, tiny.cfg.action_horizon, tiny.cfg.action_dim, generator=torch.Generator().manual_seed(1)
    )
    a = tiny.sample_actions(b, noise=noise, num_steps=4, use_cache=True)
    u = tiny.sample_actions(b, noise=noise, num_steps=4, use_cache=False)
    assert a.shape == (3, tiny.cfg.action_horizon, 59)
    torch.testing.assert_close(a, u, rtol=0, atol=1e-5)
    assert torch.isfinite(a).all()


@torch.no_grad()
def test_sampling_is_euler_on_the_velocity_field(tiny, batch):
    """One step from t=1 is noise - v(noise, 1): pi0's convention (t=1 noise, dt=-1)."""
    noise = torch.randn(3, tiny.cfg.action_horizon, 59)
    a = tiny.sample_actions(batch, noise=noise, num_steps=1)
    prefix, pad, _, _ = tiny.embed_prefix(batch)
    state = tiny.embed_state(batch["state"], batch["state_mask"])
    v = tiny.velocity(prefix, pad, state, noise, torch.ones(3))
    torch.testing.assert_close(a, noise - v, rtol=0, atol=1e-5)


@torch.no_grad()
def test_masked_camera_and_tokens_do_not_matter(tiny, batch):
    noise = torch.randn(3, tiny.cfg.action_horizon, 59)
    a = tiny.sample_actions(batch, noise=noise, num_steps=2)
    b = dict(batch)
    b["images"] = batch["images"].clone()
    b["images"][1, -1] = -1.0  # the masked camera's pixels
    b["tokens"] = batch["tokens"].masked_fill(~batch["token_mask"], 7)
    torch.testing.assert_close(tiny.sample_actions(b, noise=noise, num_steps=2), a, rtol=0, atol=1e-6)
    # the same camera unmasked does matter
    b["image_masks"] = torch.ones_like(batch["image_masks"])
    assert not torch.allclose(tiny.sample_actions(b, noise=noise, num_steps=2)[1], a[1], atol=1e-6)


@torch.no_grad()
def test_images_of_other_sizes_are_resized_with_padding(tiny, batch):
    b = dict(batch, images=torch.rand(3, 2, 3, 24, 40) * 2 - 1)
    assert tiny.sample_actions(b, num_steps=1).shape == (3, tiny.cfg.action_horizon, 59)


@torch.no_grad()
def test_uint8_canvases_are_scaled_on_the_device_as_the_loaders_float_images(tiny, batch):
    from innon.space.images import canvas_to_model

    u8 = torch.from_numpy(
        np.random.default_rng(0).integers(0, 256, tuple(batch["images"].shape), dtype=np.uint8)
    )
    noise = torch.randn(3, tiny.cfg.action_horizon, 59)
    a = tiny.sample_actions(dict(batch, images=u8), noise=noise, num_steps=2)
    b = tiny.sample_actions(dict(batch, images=canvas_to_model(u8)), noise=noise, num_steps=2)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.allclose(tiny.sample_actions(batch, noise=noise, num_steps=2), a, atol=1e-6)


def test_masked_slots_and_padded_steps_contribute_nothing(tiny, batch):
    torch.manual_seed(0)
    noise = torch.randn_like(batch["actions"])
    time = torch.rand(3)
    ref = tiny.compute_loss(batch, noise=noise, time=time)
    # garbage in every invalid slot and padded step of actions and state
    b = dict(batch)
    b["actions"] = torch.where(
        batch["action_mask"], batch["actions"], torch.randn_like(batch["actions"]) * 100
    )
    b["state"] = torch.where(batch["state_mask"], batch["state"], torch.randn_like(batch["state"]) * 100)
    out = tiny.compute_loss(b, noise=noise, time=time)
    torch.testing.assert_close(out["fm_loss"], ref["fm_loss"], rtol=0, atol=1e-6)
    torch.testing.assert_close(out["disc_loss"], ref["disc_loss"], rtol=0, atol=1e-6)
    # fm_loss is the mean over valid entries only
    with torch.no_grad():
        prefix, pad, _, _ = tiny.embed_prefix(batch)
        state = tiny.embed_state(batch["state"], batch["state_mask"])
        actions = batch["actions"] * batch["action_mask"]
        t = time[:, None, None]
        v = tiny.velocity(prefix, pad, state, t * noise + (1 - t) * actions, time)
        err = (v - (noise - actions))[batch["action_mask"]] ** 2
    torch.testing.assert_close(ref["fm_loss"].detach(), err.mean(), rtol=1e-5, atol=1e-6)
    assert ref["loss"].item() == pytest.approx(
        ref["fm_loss"].item() + 0.1 * ref["disc_loss"].item(), rel=1e-6
    )


def test_grl_gradient_is_minus_coef_times_discriminator_gradient():
    torch.manual_seed(0)
    coef = 0.37
    cfg = get_config("tiny")
    model = Human0(
        cfg.replace(discriminator=cfg.discriminator.__class__(dim=64, num_heads=4, mlp_dim=64, grl_coef=coef))
    )
    vis = torch.randn(4, 6, cfg.backbone.width, requires_grad=True)
    st = torch.randn(4, cfg.expert.width, requires_grad=True)
    vmask = torch.ones(4, 6, dtype=torch.bool)
    vmask[0, 3:] = False
    y = torch.tensor([1.0, 0.0, 1.0, 0.0])
    loss, _ = model.discriminator.loss(model.discriminate(vis, vmask, st), y)
    g_vis, g_st, *g_par = torch.autograd.grad(loss, [vis, st, *model.discriminator.parameters()])
    loss2, _ = model.discriminator.loss(model.discriminator(vis, vmask, st), y)
    r_vis, r_st, *r_par = torch.autograd.grad(loss2, [vis, st, *model.discriminator.parameters()])
    torch.testing.assert_close(g_vis, -coef * r_vis)
    torch.testing.assert_close(g_st, -coef * r_st)
    assert g_vis.abs().sum() > 0 and g_st.abs().sum() > 0
    for a, b in zip(g_par, r_par):  # the discriminator itself still descends on L_D
        torch.testing.assert_close(a, b)


def test_grl_ramp_schedule():
    disc_cls = get_config("tiny").discriminator.__class__
    cfg = disc_cls(grl_coef=2.0, grl_schedule="ganin", grl_ramp_steps=100)
    assert grl_coefficient(cfg, 0) == 0.0
    assert grl_coefficient(cfg, 50) == pytest.approx(2.0 * (2 / (1 + torch.e**-5) - 1))
    assert grl_coefficient(cfg, 10_000) == pytest.approx(2.0 * (2 / (1 + torch.e**-10) - 1))
    assert grl_coefficient(disc_cls(grl_coef=0.5, grl_schedule="constant"), 3) == 0.5
    # Ganin's schedule is the default, over the run's training progress p = step / total steps
    default = disc_cls()
    assert default.grl_schedule == "ganin" and default.grl_ramp_steps == 0
    assert grl_coefficient(default, 250, total_steps=1000) == pytest.approx(2 / (1 + torch.e**-2.5) - 1)
    with pytest.raises(ValueError, match="total steps"):
        grl_coefficient(default, 250)
    model = Human0(get_config("tiny"))
    model.set_step(500, 1000)
    assert model.grl_coef == pytest.approx(2 / (1 + torch.e**-5) - 1)


def test_disc_loss_is_the_papers_per_class_formula():
    """L_D = -E_human[log D] - E_robot[log(1 - D)]: per-class means summed, on a hand-made batch."""
    import math

    logits = torch.tensor([2.0, -1.0, 0.5, -3.0, 1.0])
    is_human = torch.tensor([1, 1, 1, 0, 0])

    def sig(z):
        return 1 / (1 + math.exp(-z))

    want = (
        -(math.log(sig(2.0)) + math.log(sig(-1.0)) + math.log(sig(0.5))) / 3
        - (math.log(1 - sig(-3.0)) + math.log(1 - sig(1.0))) / 2
    )
    d = embodiment_loss(logits, is_human)
    assert d["loss"].item() == pytest.approx(want, rel=1e-6)
    # not one batch-mean BCE (which weighs the classes by their share of the batch)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, is_human.float())
    assert abs(d["loss"].item() - bce.item()) > 0.1
    # accuracy 3/5 (human 2.0, 0.5 right; robot -3.0 right); balanced = mean(2/3, 1/2)
    assert d["acc"].item() == pytest.approx(3 / 5)
    assert d["balanced_acc"].item() == pytest.approx((2 / 3 + 1 / 2) / 2)
    assert d["chance"].item() == pytest.approx(2 * math.log(2))
    # a class absent from the batch contributes 0
    only_h = embodiment_loss(logits[:3], is_human[:3])
    assert only_h["loss"].item() == pytest.approx(
        -(math.log(sig(2.0)) + math.log(sig(-1.0)) + math.log(sig(0.5))) / 3, rel=1e-6
    )
    assert only_h["chance"].item() == pytest.approx(math.log(2))
    assert only_h["balanced_acc"].item() == pytest.approx(2 / 3)
    # D = 0.5 everywhere is chance: 2 ln 2 whatever the batch's human share
    for share in ([1, 0], [1, 1, 1, 0], [1, 0, 0, 0, 0, 0]):
        y = torch.tensor(share)
        assert embodiment_loss(torch.zeros(len(y)), y)["loss"].item() == pytest.approx(2 * math.log(2))
    # large logits stay finite
    assert torch.isfinite(embodiment_loss(torch.tensor([-200.0, 200.0]), torch.tensor([1, 0]))["loss"])


def test_compute_loss_uses_the_per_class_disc_loss(tiny, batch):
    out = tiny.compute_loss(batch)
    logits = out["disc_logits"]
    assert out["disc_loss"].item() == pytest.approx(
        embodiment_loss(logits, batch["is_human"])["loss"].item(), rel=1e-6
    )
    for k in ("disc_acc", "disc_bal_acc", "disc_chance", "grl_coef"):
        assert out[k].ndim == 0, k


def test_disc_gradient_reaches_the_encoders(tiny, batch):
    model = Human0(get_config("tiny"))
    out = model.compute_loss(batch)
    model.zero_grad()
    out["disc_loss"].backward()
    assert model.state_mlp[0].weight.grad.abs().sum() > 0
    assert model.vision_proj.weight.grad.abs().sum() > 0
    assert 0.0 <= out["disc_acc"].item() <= 1.0


def test_pi0_baseline_has_no_discriminator_and_pads_to_32():
    torch.manual_seed(0)
    cfg = get_config(
        "tiny", projections="pi0", state_dim=32, action_dim=32, discriminator=get_config("pi0").discriminator
    )
    model = Human0(cfg)
    b = make_batch(model)
    b["state"], b["state_mask"] = b["state"][:, :14], b["state_mask"][:, :14]
    b["actions"], b["action_mask"] = b["actions"][..., :14], b["action_mask"][..., :14]
    out = model.compute_loss(b)
    assert model.discriminator is None and torch.equal(out["loss"], out["fm_loss"])
    # no discriminator: no discriminator metrics at all (not an accuracy of 0)
    assert set(out) == {"loss", "fm_loss"}
    assert model.sample_actions(b, num_steps=1).shape == (3, cfg.action_horizon, 32)
    b["state"] = torch.randn(3, 40)
    with pytest.raises(ValueError, match="exceeds"):
        model.sample_actions(b)


def test_extract_features_shapes(tiny, batch):
    with torch.no_grad():
        f = tiny.extract_features(batch)
    n = batch["images"].shape[1] * tiny.cfg.vision.num_tokens
    assert f["visual"].shape == (3, n, tiny.cfg.backbone.width)
    assert f["visual_mask"].shape == (3, n) and not f["visual_mask"][1, -1]
    assert f["state_latent"].shape == f["state_token"].shape == (3, tiny.cfg.expert.width)


def test_tiny_model_overfits_a_small_batch():
    """With the noise and times held fixed the regression target is fixed: the loss must collapse."""
    torch.manual_seed(0)
    model = Human0(get_config("tiny"))
    b = make_batch(model, bsz=2, ncam=1)
    noise = torch.randn_like(b["actions"])
    time = torch.tensor([0.3, 0.8])
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(40):
        out = model.compute_loss(b, noise=noise, time=time)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["fm_loss"].item())
    assert losses[-1] < 0.05 * losses[0], losses[::10]


def test_gradient_checkpointing_gives_the_same_loss_and_gradients(batch):
    torch.manual_seed(0)
    model = Human0(get_config("tiny")).train()
    noise, time = torch.randn_like(batch["actions"]), torch.rand(3)
    grads = []
    for ckpt in (False, True):
        model.gradient_checkpointing_enable(ckpt)
        model.zero_grad()
        out = model.compute_loss(batch, noise=noise, time=time)
        out["loss"].backward()
        grads.append(
            (
                out["loss"].detach(),
                model.language_model.layers[0].mlp.up_proj.weight.grad.clone(),
                model.vision_tower.embeddings.patch_embedding.weight.grad.clone(),
            )
        )
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b)


def test_bfloat16_forward_and_sampling_are_finite(batch):
    torch.manual_seed(0)
    model = Human0(get_config("tiny")).to(torch.bfloat16)
    out = model.compute_loss(batch)
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and out["fm_loss"].dtype == torch.float32
    with torch.no_grad():
        a = model.sample_actions(batch, num_steps=2)
    assert a.dtype == torch.float32 and torch.isfinite(a).all()


def test_missing_labels_are_a_clear_error(tiny, batch):
    b = {k: v for k, v in batch.items() if k != "is_human"}
    with pytest.raises(KeyError, match="is_human"):
        tiny.compute_loss(b)
