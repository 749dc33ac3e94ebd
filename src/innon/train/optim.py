"""AdamW, warm-up + cosine decay, EMA weights."""

from __future__ import annotations

import math

import torch
from torch import nn

from .recipes import OptimSpec


def lr_at(step: int, spec: OptimSpec, decay_steps: int) -> float:
    """Linear warm-up from lr/(warmup+1) to lr, then cosine decay to min_lr at ``decay_steps`` (openpi)."""
    if spec.warmup_steps > 0 and step < spec.warmup_steps:
        return spec.lr * (step + 1) / (spec.warmup_steps + 1)
    span = max(decay_steps - spec.warmup_steps, 1)
    p = min(max(step - spec.warmup_steps, 0) / span, 1.0)
    return spec.min_lr + 0.5 * (spec.lr - spec.min_lr) * (1 + math.cos(math.pi * p))


def is_discriminator_param(name: str) -> bool:
    """Parameters of the embodiment discriminator (also under DDP's ``module.`` or peft's prefixes)."""
    return name.startswith("discriminator.") or ".discriminator." in name


def param_groups(model: nn.Module, weight_decay: float, disc_lr_scale: float = 1.0) -> list[dict]:
    """No weight decay on biases, norms and embeddings (1-d tensors), as is usual; the
    discriminator's parameters in groups of their own whose learning rate is ``disc_lr_scale``
    times the policy's at every step (``lr_scale``, applied by :func:`set_lr`)."""
    buckets: dict[tuple[bool, bool], list] = {}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        buckets.setdefault((is_discriminator_param(name), p.ndim >= 2), []).append(p)
    groups = []
    for disc in (False, True):
        for decay in (True, False):
            params = buckets.get((disc, decay))
            if params:
                groups.append(
                    {
                        "params": params,
                        "weight_decay": weight_decay if decay else 0.0,
                        "lr_scale": disc_lr_scale if disc else 1.0,
                    }
                )
    return groups


def build_optimizer(model: nn.Module, spec: OptimSpec, disc_lr_scale: float = 1.0) -> torch.optim.AdamW:
    groups = param_groups(model, spec.weight_decay, disc_lr_scale)
    if not groups:
        raise ValueError("no trainable parameters (everything frozen?)")
    fused = all(p.is_cuda for g in groups for p in g["params"])
    return torch.optim.AdamW(
        groups, lr=spec.lr, betas=(spec.beta1, spec.beta2), eps=spec.eps, fused=fused or None
    )


def set_lr(opt: torch.optim.Optimizer, lr: float) -> None:
    """The schedule's lr for this step, times each group's ``lr_scale`` (the discriminator's own lr)."""
    for g in opt.param_groups:
        g["lr"] = lr * g.get("lr_scale", 1.0)


class EMA:
    """Exponential moving average of the trainable parameters (fp32 copies, same sharding)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.decay = decay
        self.names = [n for n, p in model.named_parameters() if p.requires_grad]
        self.shadow = [p.detach().clone().float() for n, p in model.named_parameters() if p.requires_grad]

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        params = [p.detach() for _, p in model.named_parameters() if p.requires_grad]
        for s, p in zip(self.shadow, params):
            s.lerp_(p.float(), 1.0 - self.decay)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {n: _full(s) for n, s in zip(self.names, self.shadow)}

    def load_state_dict(self, sd: dict[str, torch.Tensor]) -> None:
        missing = [n for n in self.names if n not in sd]
        if missing:
            raise KeyError(f"EMA state lacks {missing[:3]}...")
        for n, s in zip(self.names, self.shadow):
            src = sd[n].to(s.device, torch.float32)
            if hasattr(s, "device_mesh"):  # DTensor shard: take our piece of the full tensor
                from torch.distributed.tensor import distribute_tensor

                src = distribute_tensor(src, s.device_mesh, s.placements)
            s.copy_(src)


def _full(t: torch.Tensor) -> torch.Tensor:
    return t.full_tensor() if hasattr(t, "full_tensor") else t
