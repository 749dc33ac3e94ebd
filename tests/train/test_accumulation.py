"""Gradient accumulation: the step's micro-batches give the gradient of the global batch in one piece,
and ``micro_batch_size`` keeps the global batch at any world size."""

from __future__ import annotations

import pytest
import torch

from innon.train import RecipeError, resolve
from innon.train.build import build_data, build_model, prepare_model
from innon.train.dist import DistInfo
from innon.train.loop import StepSpec, _StepBatches, accumulate_gradients


def _grads(model, data, recipe, accum: int, step: int) -> tuple[dict[str, torch.Tensor], dict]:
    """The parameters' gradient after one step of `accum` micro-batches (same global batch)."""
    info = DistInfo()
    state = data.stream.state_dict()
    for _ in range(step):  # the global batch of `step` of the run
        data.stream.take(recipe.batch_size)
    batches = _StepBatches(data.stream, step, step + 1, recipe.batch_size, info, accum)
    (_, plan), *_ = list(batches)
    data.stream.load_state_dict(state)  # the next call draws the same global batch
    micro = [(data.collate([data.dataset[i] for i in ids]), pos) for ids, pos in plan]
    model.zero_grad(set_to_none=True)
    spec = StepSpec.for_model(model, model, recipe, info, augment=data.augment)
    sums, _ = accumulate_gradients(model, model, micro, step, spec)
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}, sums


@pytest.mark.parametrize("discriminator", [True, False])
def test_accumulated_gradient_equals_the_big_batch_gradient(mixed_dataset, discriminator, one_torch_thread):
    # constant GRL coefficient: the encoders get the discriminator's reversed gradient from step 0
    recipe = resolve(
        "demo",
        ["--data.path", str(mixed_dataset), "--batch-size", "8", "--steps", "10",
         f"model.discriminator.enabled={str(discriminator).lower()}", "model.discriminator.grl_schedule=constant"],
    )  # fmt: skip
    torch.manual_seed(0)
    model = prepare_model(build_model(recipe), recipe)
    model.fit_vocabulary(["pick up the cube", "wave hello"])
    model.train()
    data = build_data(recipe, model)
    # micro-batches of one sample: each holds one class only, so plain averaging of the
    # micro-batches' per-class means would be off by 2 (the sampler balances each batch)
    step = 3
    assert human_shares(data, recipe, step) == {0, 1}
    big, s1 = _grads(model, data, recipe, accum=1, step=step)
    acc, s4 = _grads(model, data, recipe, accum=8, step=step)
    assert big.keys() == acc.keys() and len(big) > 10
    scale = max(float(g.abs().max()) for g in big.values())
    worst = max(float((big[k] - acc[k]).abs().max()) for k in big)
    assert worst <= 1e-5 * scale, (worst, scale)
    # the logged losses are the global batch's too
    assert s4["fm_loss"] == pytest.approx(s1["fm_loss"], rel=1e-5)
    if discriminator:
        assert any(k.startswith("discriminator.") for k in big)
        assert s4["disc_loss"] == pytest.approx(s1["disc_loss"], rel=1e-5)


def human_shares(data, recipe, step: int) -> set[int]:
    """The human counts of the 8 micro-batches of `step` (the stream is left as it was)."""
    state = data.stream.state_dict()
    for _ in range(step):
        data.stream.take(recipe.batch_size)
    (_, plan), *_ = list(_StepBatches(data.stream, step, step + 1, recipe.batch_size, DistInfo(), 8))
    data.stream.load_state_dict(state)
    return {sum(bool(data.dataset[i]["is_human"]) for i in ids) for ids, _ in plan}


def test_micro_batch_size_keeps_the_global_batch_on_fewer_gpus():
    r = resolve("pretrain", [])
    assert r.batch_size == 160 and r.micro_batch_size == 20
    # 8 GPUs: no accumulation; 4: 2 x 20; 1: 8 x 20; 16 (2 nodes x 8): 10 each, once; 2 x 1 CPU: 4 x 20
    assert {w: r.accumulation(w) for w in (8, 4, 2, 1, 16)} == {8: 1, 4: 2, 2: 4, 1: 8, 16: 1}
    odd = resolve("pretrain", ["--micro-batch-size", "12"])
    assert odd.accumulation(1) == 16  # 160 / 16 = 10 <= 12: the fewest even split
    with pytest.raises(RecipeError, match="not divisible by the 3 processes"):
        r.check(world_size=3)
    with pytest.raises(RecipeError, match="grad_accum or micro_batch_size, not both"):
        resolve("pretrain", ["--grad-accum", "2"]).check(world_size=1)


def test_model_compile_switch():
    from innon.model.human0 import shared_layer

    r = resolve("demo", ["compile=true"])
    model = prepare_model(build_model(r), r)
    assert model._layer_fn is not shared_layer  # the compiled layer (compiles on first use)
    with pytest.raises(RecipeError, match="compile is not supported with parallel=fsdp"):
        resolve("pretrain", ["compile=true"]).check(world_size=8)
