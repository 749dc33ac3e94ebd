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


def grl_coefficient(cfg: DiscriminatorConfig, step: int | None, total_steps: int | None = None) -> float:
    """The GRL coefficient at a training step.

    ``constant``: ``grl_coef`` throughout. ``ganin`` (Ganin et al. 2016, section 5.2.2):
    ``grl_coef * (2 / (1 + exp(-10 p)) - 1)`` over the training progress ``p = step / ramp`` (clipped
    to [0, 1]), ``ramp`` = ``grl_ramp_steps`` or, when that is 0, the run's ``total_steps``. The
    reversed gradient starts at 0 while the discriminator is still random and reaches ~grl_coef
    near the end, which keeps the game from oscillating early. Outside training (no step) the full
    coefficient applies.
    """
    if cfg.grl_schedule == "constant" or step is None:
        return cfg.grl_coef
    ramp = cfg.grl_ramp_steps or total_steps
    if not ramp:
        raise ValueError(
            "grl_schedule 'ganin' with grl_ramp_steps 0 ramps over the run: set_step(step, total_steps) "
            "needs the run's total steps"
        )
    p = min(max(step / ramp, 0.0), 1.0)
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
        """The paper's L_D and the batch accuracy; see :func:`embodiment_loss`."""
        d = embodiment_loss(logits, is_human)
        return d["loss"], d["acc"]


def embodiment_loss(logits: torch.Tensor, is_human: torch.Tensor) -> dict[str, torch.Tensor]:
    """L_D as the paper writes it (eq. 3): ``-E_human[log D(m_h)] - E_robot[log(1 - D(m_r))]``.

    Each class's expectation is the mean over that class's samples in the batch, and the two are
    summed, so the loss does not depend on the batch's human share (one batch-mean BCE would halve
    it on balanced batches and reward predicting "human" on 70 % human batches). A class absent
    from the batch contributes 0. D = sigmoid(logit), human = 1, robot = 0.

    -> ``loss``; ``loss_human``, ``loss_robot`` (its two terms, for exact gradient accumulation
    over micro-batches); ``acc`` (fraction right), ``balanced_acc`` (mean of the present classes'
    recalls), ``chance`` (the loss of D = 0.5: ln 2 per present class), all 0-d tensors.
    """
    z = logits.float()
    human = is_human.to(z.device).bool()
    robot = ~human
    # -log D = softplus(-z), -log(1 - D) = softplus(z): stable for large |z|
    nh, nr = human.sum(), robot.sum()
    loss_h = torch.where(human, F.softplus(-z), 0.0).sum() / nh.clamp_min(1)
    loss_r = torch.where(robot, F.softplus(z), 0.0).sum() / nr.clamp_min(1)
    pred = z > 0
    right = (pred == human).float()
    rec_h = (right * human).sum() / nh.clamp_min(1)
    rec_r = (right * robot).sum() / nr.clamp_min(1)
    present = (nh > 0).float() + (nr > 0).float()
    return {
        "loss": loss_h + loss_r,
        "loss_human": loss_h,
        "loss_robot": loss_r,
        "acc": right.mean(),
        "balanced_acc": (rec_h * (nh > 0) + rec_r * (nr > 0)) / present.clamp_min(1),
        "chance": present * math.log(2.0),
    }
