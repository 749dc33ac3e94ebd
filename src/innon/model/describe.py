"""Parameter counts per component, built on the meta device (no memory for the weights)."""

from __future__ import annotations

import torch

from .config import Human0Config

# pi0's parameter count as published (pi0 paper: 3.3 B = 3 B PaliGemma + 300 M action expert)
PI0_PUBLISHED = 3.3e9


def _count(module) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def describe(cfg: Human0Config) -> dict:
    """{component: params} plus total; the model is built on ``meta`` so a 3 B config costs nothing."""
    from .human0 import Human0

    with torch.device("meta"):
        m = Human0(cfg, tokenizer=None)
    lm = m.language_model
    comps = {
        "vision_tower (SigLIP)": _count(m.vision_tower),
        "vision_proj": _count(m.vision_proj),
        "backbone embeddings": _count(lm.embed_tokens),
        "backbone layers + norm": _count(lm) - _count(lm.embed_tokens),
        "action_expert": _count(m.action_expert),
        "state/action projections": sum(
            _count(getattr(m, n, None))
            for n in (
                "state_proj",
                "state_mlp",
                "action_in_proj",
                "action_out_proj",
                "action_out_mlp",
                "action_time_mlp_in",
                "action_time_mlp_out",
            )
        ),
        "discriminator": _count(m.discriminator),
    }
    total = _count(m)
    assert total == sum(comps.values()), "component counts do not cover the model"
    return {"config": cfg.name, "components": comps, "total": total}
