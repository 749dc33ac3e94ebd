"""`Policy`: what training, the server and the probes ask of a model (`Human0` is one).

The model's side of the batch boundary: ``compute_loss`` and ``sample_actions`` read a batch keyed
by `innon.space.keys` (``IMAGES``, ``TOKENS``, ``STATE``, ``ACTIONS``, ...), and ``cfg`` says the
sizes the trainer draws noise at. Both protocols are ``runtime_checkable``: `innon.train` refuses,
by ``isinstance``, a model that is not a Policy (a clear ``TypeError`` before any step) instead of
guessing its attributes.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import torch


@runtime_checkable
class PolicyConfig(Protocol):
    """The part of a model's config the trainer reads (`Human0Config` is one)."""

    name: str
    action_horizon: int  # H: the chunk the model predicts
    action_dim: int  # the action width the model works at (noise is drawn at (H, action_dim))
    discriminator: Any  # has .enabled and .loss_weight (L = L_FM + loss_weight * L_D)

    def to_dict(self) -> dict[str, Any]: ...


@runtime_checkable
class Policy(Protocol):
    """A trainable action-chunk policy (`innon.model.Human0`)."""

    cfg: PolicyConfig

    def compute_loss(
        self,
        batch: Mapping[str, Any],
        noise: torch.Tensor | None = None,
        time: torch.Tensor | None = None,
        keep_disc_inputs: bool = False,
    ) -> dict[str, torch.Tensor]:
        """-> ``loss`` (what is minimised), ``fm_loss`` and, with a discriminator, ``disc_loss``,
        ``disc_loss_human`` / ``disc_loss_robot`` and ``disc_inputs`` when ``keep_disc_inputs``.
        ``noise`` (B, H, action_dim) and ``time`` (B,) are the flow-matching draws (the trainer
        hands them in, seeded per sample, for determinism)."""
        ...

    def sample_actions(self, batch: Mapping[str, Any], noise: torch.Tensor | None = None) -> torch.Tensor:
        """-> (B, H, action_dim) actions in the normalised space."""
        ...

    def set_step(self, step: int | None, total_steps: int | None = None) -> None:
        """The training step and the run's length (schedules inside the model: the GRL ramp)."""
        ...
