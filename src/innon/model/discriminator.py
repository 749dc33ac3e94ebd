"""Embodiment discriminator with a gradient reversal layer (Ganin et al. 2016; paper eq. 2-4).

m = Attn(concat(v, x)): a learned query attends over the projected SigLIP visual tokens v and the
state latent x; an MLP maps m to one logit (human = 1, robot = 0). The GRL is the identity forward
and multiplies the gradient by -coef backward, so the discriminator minimises L_D while the
encoders upstream of the GRL maximise it.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import DiscriminatorConfig


class _GradReverse(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, coef: float) -> torch.Tensor:
        ctx.coef = coef
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return -ctx.coef * grad, None


def grad_reverse(x: torch.Tensor, coef: float) -> torch.Tensor:
    return _GradReverse.apply(x, coef)


def grl_coefficient(cfg: DiscriminatorConfig, step: int | None) -> float:
    """The GRL coefficient at a training step (constant, or Ganin's ramp from 0 to ``grl_coef``)."""
    if cfg.grl_schedule == "constant" or step is None:
        return cfg.grl_coef
    p = min(max(step / max(cfg.grl_ramp_steps, 1), 0.0), 1.0)
    return cfg.grl_coef * (2.0 / (1.0 + math.exp(-10.0 * p)) - 1.0)


class EmbodimentDiscriminator(nn.Module):
    """Attention pooling over [visual tokens, state latent] -> MLP -> one logit."""

    def __init__(self, cfg: DiscriminatorConfig, visual_width: int, state_width: int) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.dim
        self.visual_in = nn.Linear(visual_width, d)
        self.state_in = nn.Linear(state_width, d)
        # token-type embedding so the pooling can tell visual tokens from the state latent
        self.type_embed = nn.Parameter(torch.zeros(2, d))
        self.query = nn.Parameter(torch.randn(1, 1, d) * d**-0.5)
        self.pool = nn.MultiheadAttention(d, cfg.num_heads, batch_first=True)
        self.norm = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, cfg.mlp_dim), nn.GELU(), nn.Linear(cfg.mlp_dim, 1))

    def pooled(self, visual: torch.Tensor, visual_mask: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """m (B, dim) from visual (B, N, Wv), visual_mask (B, N) and state latent (B, Ws)."""
        tokens = torch.cat(
            [
                self.visual_in(visual) + self.type_embed[0],
                (self.state_in(state) + self.type_embed[1])[:, None],
            ],
            dim=1,
        )
        valid = torch.cat([visual_mask, torch.ones_like(visual_mask[:, :1])], dim=1)
        q = self.query.expand(tokens.shape[0], -1, -1).to(tokens.dtype)
        m, _ = self.pool(q, tokens, tokens, key_padding_mask=~valid, need_weights=False)
        return self.norm(m[:, 0])

    def forward(self, visual: torch.Tensor, visual_mask: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.pooled(visual, visual_mask, state))[:, 0]

    @staticmethod
    def loss(logits: torch.Tensor, is_human: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """BCE (human = 1, robot = 0) and accuracy."""
        target = is_human.to(logits.dtype)
        loss = F.binary_cross_entropy_with_logits(logits.float(), target.float())
        acc = ((logits > 0).to(target.dtype) == target).float().mean()
        return loss, acc
