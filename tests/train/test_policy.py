"""The model boundary: `innon.model.Policy` is what the loop asks of a model; Human0 is one, and a
model that is not is refused before any step, naming what it lacks."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from innon.model import Human0, Policy, PolicyConfig, get_config
from innon.train import resolve
from innon.train.loop import as_policy, train


def test_human0_is_a_policy():
    model = Human0(get_config("tiny"))
    assert isinstance(model, Policy) and isinstance(model.cfg, PolicyConfig)
    assert as_policy(model) is model


class LossOnly(nn.Module):
    """A model with a loss but none of the rest of the protocol."""

    def __init__(self):
        super().__init__()
        self.w = nn.Parameter(torch.zeros(1))

    def compute_loss(self, batch, noise=None, time=None, keep_disc_inputs=False):
        return {"loss": self.w.sum()}


def test_train_refuses_a_model_that_is_not_a_policy(mixed_dataset, tmp_path):
    recipe = resolve(
        "demo",
        ["--data.path", str(mixed_dataset), "--steps", "1", "--out-dir", str(tmp_path), "--no-progress"],
    )
    assert not isinstance(LossOnly(), Policy)
    with pytest.raises(
        TypeError, match="LossOnly is not an innon.model.Policy: it has no cfg, sample_actions, set_step"
    ):
        train(recipe, model=LossOnly())
    assert not (tmp_path / "checkpoints").exists()
