"""The fast paths give the eager model's results: fused SDPA attention vs pi0's eager attention (sampling,
loss and gradients, with padded prompts and a missing camera: fully masked rows), the fixed-shape
Sampler and its torch.compile'd graphs vs ``sample_actions``; CUDA graphs where a GPU is present."""

from __future__ import annotations

import pytest
import torch

from innon.model import Human0, get_config
from innon.model.sampler import Sampler

from .conftest import make_batch


def _max(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.float() - b.float()).abs().max())


@pytest.fixture(scope="module")
def model() -> Human0:
    torch.manual_seed(0)
    return Human0(get_config("tiny")).eval()


def test_sdpa_attention_equals_eager_for_sampling(model):
    batch = make_batch(model, bsz=3, ncam=2, actions=False)
    assert not batch["token_mask"].all() and not batch["image_masks"].all()  # masked rows exist
    noise = torch.randn(
        3, model.cfg.action_horizon, model.cfg.action_dim, generator=torch.Generator().manual_seed(1)
    )
    out = {}
    for impl in ("eager", "sdpa"):
        model.set_attention(impl)
        out[impl] = [model.sample_actions(batch, noise=noise, use_cache=c) for c in (True, False)]
    model.set_attention("sdpa")
    scale = float(out["eager"][0].abs().max())
    for cached, uncached in zip(out["eager"], out["sdpa"]):
        assert torch.isfinite(uncached).all()
        assert _max(cached, uncached) <= 1e-5 * scale


def test_sdpa_attention_equals_eager_for_the_loss_and_its_gradients():
    torch.manual_seed(0)
    m = Human0(get_config("tiny")).train()
    batch = make_batch(m, bsz=3, ncam=2)
    g = torch.Generator().manual_seed(2)
    noise = torch.randn(3, m.cfg.action_horizon, m.cfg.action_dim, generator=g)
    t = torch.tensor([0.9, 0.4, 0.05])
    grads, losses = {}, {}
    for impl in ("eager", "sdpa"):
        m.set_attention(impl).zero_grad(set_to_none=True)
        out = m.compute_loss(batch, noise=noise, time=t)
        out["loss"].backward()
        losses[impl] = float(out["loss"].detach())
        grads[impl] = {n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None}
    assert losses["sdpa"] == pytest.approx(losses["eager"], rel=1e-5)
    assert grads["eager"].keys() == grads["sdpa"].keys()
    scale = max(float(v.abs().max()) for v in grads["eager"].values())
    assert max(_max(grads["eager"][k], grads["sdpa"][k]) for k in grads["eager"]) <= 1e-5 * scale


def test_bf16_sdpa_sampling_matches_eager_to_bf16_precision():
    torch.manual_seed(0)
    m = Human0(get_config("tiny")).eval().to(torch.bfloat16)
    batch = make_batch(m, bsz=2, ncam=1, actions=False)
    noise = torch.randn(2, m.cfg.action_horizon, m.cfg.action_dim)
    a = m.set_attention("eager").sample_actions(batch, noise=noise)
    b = m.set_attention("sdpa").sample_actions(batch, noise=noise)
    assert torch.isfinite(b).all()
    assert _max(a, b) <= 0.05 * float(a.abs().max())


def test_sampler_equals_sample_actions(model):
    batch = make_batch(model, bsz=2, ncam=2, actions=False)
    noise = torch.randn(2, model.cfg.action_horizon, model.cfg.action_dim)
    ref = model.sample_actions(batch, noise=noise)
    assert _max(Sampler(model)(batch, noise), ref) == 0.0
    assert Sampler(model, num_steps=3)(batch, noise).shape == ref.shape


def test_compiled_sampler_equals_eager(model):
    # aot_eager: Dynamo's capture and AOTAutograd's functionalised graphs as inductor gets them, without
    # inductor's C++ code generation (over a minute on a shared CPU; by hand: 7e-7 from eager)
    sampler = Sampler(model, compile=True, compile_backend="aot_eager")
    for bsz in (1, 2):
        batch = make_batch(model, bsz=bsz, ncam=1, seed=bsz, actions=False)
        noise = torch.randn(bsz, model.cfg.action_horizon, model.cfg.action_dim)
        ref = model.sample_actions(batch, noise=noise)
        for _ in range(2):  # the second call reuses the graph
            assert _max(sampler(batch, noise), ref) <= 1e-5 * float(ref.abs().max())


def test_cuda_graph_needs_a_cuda_model(model):
    with pytest.raises(ValueError, match="cuda_graph needs the model on a CUDA device"):
        Sampler(model, cuda_graph=True)


@pytest.mark.skipif(
    not torch.cuda.is_available(), reason="no CUDA device: the CUDA graph path runs on a GPU only"
)
def test_cuda_graph_replay_equals_eager():
    torch.manual_seed(0)
    m = Human0(get_config("tiny")).eval().cuda()
    batch = {k: v.cuda() for k, v in make_batch(m, bsz=2, ncam=1, actions=False).items()}
    sampler = Sampler(m, cuda_graph=True)
    for seed in (0, 1):  # new inputs are copied into the captured graph's buffers
        noise = torch.randn(2, m.cfg.action_horizon, m.cfg.action_dim, device="cuda", generator=None)
        batch["state"] = torch.randn_like(batch["state"]) * (seed + 1)
        ref = m.sample_actions(batch, noise=noise)
        assert _max(sampler(batch, noise), ref) <= 1e-5 * float(ref.abs().max())


def test_compiled_layers_give_the_eager_loss_gradients_and_samples():
    # regional compilation: one traced layer serves every layer (the modules are arguments)
    torch.manual_seed(0)
    m = Human0(get_config("tiny")).train()
    batch = make_batch(m, bsz=3, ncam=2)
    noise = torch.randn(3, m.cfg.action_horizon, m.cfg.action_dim, generator=torch.Generator().manual_seed(3))
    t = torch.tensor([0.8, 0.3, 0.1])

    def loss_and_grads():
        m.zero_grad(set_to_none=True)
        out = m.compute_loss(batch, noise=noise, time=t)
        out["loss"].backward()
        return float(out["loss"].detach()), {
            n: p.grad.clone() for n, p in m.named_parameters() if p.grad is not None
        }

    ref_loss, ref = loss_and_grads()
    m.eval()
    ref_sample = m.sample_actions(batch, noise=noise)
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    m.compile_layers(backend="aot_eager").train()
    loss, grads = loss_and_grads()
    m.gradient_checkpointing = True  # recomputation calls the compiled layer again
    ck_loss, ck = loss_and_grads()
    m.gradient_checkpointing = False
    m.eval()
    sample = m.sample_actions(batch, noise=noise)
    # training, the prefix cache and the cached step: one graph each, whatever the depth
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] <= 3
    assert loss == pytest.approx(ref_loss, rel=1e-5) and ck_loss == pytest.approx(ref_loss, rel=1e-5)
    scale = max(float(v.abs().max()) for v in ref.values())
    for g in (grads, ck):
        # the compiled graph hands zeros (eager: None) to the backbone's last o_proj/MLP, whose
        # output nothing reads
        extra = set(g) - set(ref)
        assert set(ref) <= set(g) and all(k.startswith("language_model.layers.2.") for k in extra)
        assert all(float(g[k].abs().max()) == 0.0 for k in extra)
        assert max(_max(g[k], ref[k]) for k in ref) <= 1e-5 * scale
    assert _max(sample, ref_sample) <= 1e-5 * float(ref_sample.abs().max())
