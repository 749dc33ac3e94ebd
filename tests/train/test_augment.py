"""pi0's augmentation in the train step: on the collated batch, seeded by (seed, step, position)."""

from __future__ import annotations

import inspect

import pytest
import torch

from innon.space.images import canvas_to_model
from innon.train import get_recipe, list_recipes, resolve
from innon.train.build import build_data, build_model
from innon.train.loop import augment_images, train


@pytest.mark.parametrize("name", list_recipes())
def test_recipes_augment_on_the_batch(name):
    assert get_recipe(name).data.augment_in == "batch"
    if name in ("pretrain", "posttrain", "demo"):
        assert get_recipe(name).data.augment


def test_a_training_step_augments_the_batch_it_trains_on(mixed_dataset, tmp_path):
    args = ["--data.path", str(mixed_dataset), "--out-dir", str(tmp_path / "run"), "--batch-size", "4"]
    recipe = resolve("demo", [*args, "--steps", "1", "--no-progress", "--no-tensorboard"])
    model = build_model(recipe)
    seen: list[torch.Tensor] = []
    orig = model.compute_loss

    def recording(batch, **kw):
        seen.append(batch["images"].detach().clone())
        return orig(batch, **kw)

    recording.__signature__ = inspect.signature(orig)  # the loop reads its keyword arguments
    model.compute_loss = recording
    train(recipe, model=model)
    assert len(seen) == 1
    # what the step must have seen: the loader's evaluation images of the step's samples, augmented
    data = build_data(recipe, model)
    assert data.augment is not None and data.dataset.batch_augment is not None
    ids = data.stream.take(4)
    batch = data.collate([data.dataset[i] for i in ids])
    # the loader hands the device uint8 canvases; the augmentation scales them first
    assert batch["images"].dtype == torch.uint8
    # channels-last through the collate (no per-sample transposing copy in the workers)
    assert batch["images"].movedim(2, -1).is_contiguous()
    plain = canvas_to_model(batch["images"])
    augment_images(batch, data.augment, recipe.seed, 0, list(range(4)))
    torch.testing.assert_close(seen[0], batch["images"], rtol=0, atol=0)
    assert seen[0].dtype == torch.float32 and (seen[0] - plain).abs().mean() > 0.01
    assert seen[0].min() >= -1 and seen[0].max() <= 1
    # evaluation data (train=False) are not augmented
    assert build_data(recipe, model, train=False).augment is None
