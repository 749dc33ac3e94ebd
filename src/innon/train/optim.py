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


def param_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """No weight decay on biases, norms and embeddings (1-d tensors), as is usual."""
    decay, no_decay = [], []
    for _, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (decay if p.ndim >= 2 else no_decay).append(p)
    groups = []
    if decay:
        groups.append({"params": decay, "weight_decay": weight_decay})
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0})
    return groups


def build_optimizer(model: nn.Module, spec: OptimSpec) -> torch.optim.AdamW:
    groups = param_groups(model, spec.weight_decay)
    if not groups:
        raise ValueError("no trainable parameters (everything frozen?)")
    fused = all(p.is_cuda for g in groups for p in g["params"])
    return torch.optim.AdamW(
        groups, lr=spec.lr, betas=(spec.beta1, spec.beta2), eps=spec.eps, fused=fused or None
    )


def set_lr(opt: torch.optim.Optimizer, lr: float) -> None:
    for g in opt.param_groups:
        g["lr"] = lr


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
