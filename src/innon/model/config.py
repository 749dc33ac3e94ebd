"""Typed configs for Human0 and the one registry of named model configs.

Sizes of the ``human0``/``pi0`` entries are pi0's (DESIGN.md, Human0): SigLIP So400m/14,
Gemma 2B backbone, Gemma 300M action expert.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Literal

from innon import typed
from innon.errors import check_keys, suggest
from innon.space import layout


@dataclass(frozen=True)
class VisionSpec:
    """SigLIP vision tower (transformers' ``SiglipVisionConfig`` fields)."""

    width: int = 1152
    depth: int = 27
    mlp_dim: int = 4304
    num_heads: int = 16
    image_size: int = 224
    patch_size: int = 14

    @property
    def num_tokens(self) -> int:
        return (self.image_size // self.patch_size) ** 2


@dataclass(frozen=True)
class GemmaSpec:
    """One Gemma stack (transformers' ``GemmaConfig`` fields)."""

    width: int
    depth: int
    mlp_dim: int
    num_heads: int = 8
    num_kv_heads: int = 1
    head_dim: int = 256
    vocab_size: int = 257152
    rope_theta: float = 10000.0
    rms_norm_eps: float = 1e-6


@dataclass(frozen=True)
class DiscriminatorConfig:
    """Embodiment discriminator behind a gradient reversal layer (paper section 3.2.3).

    ``grl_schedule``: ``ganin`` (default) ramps the reversal coefficient as
    ``coef * (2 / (1 + exp(-10 p)) - 1)`` over the training progress ``p = step / grl_ramp_steps``
    (``grl_ramp_steps`` 0: the run's steps) as Ganin et al. 2016 do; ``constant`` uses ``grl_coef``
    from step 0. ``lr`` and ``updates`` are read by the trainer only (the discriminator's own
    optimiser settings live with the rest of its config, so one key sets them:
    ``--model.discriminator.lr 1e-3``).
    """

    enabled: bool = True
    loss_weight: float = 0.1  # lambda in L = L_FM + lambda * L_D
    dim: int = 512  # attention-pooling width
    num_heads: int = 8
    mlp_dim: int = 512
    grl_coef: float = 1.0
    grl_schedule: Literal["constant", "ganin"] = "ganin"
    grl_ramp_steps: int = 0
    # training: the discriminator's own learning rate (0: the policy's), with the same warm-up/decay
    lr: float = 0.0
    # training: discriminator updates per policy step; 1 = the joint step only, k > 1 adds k - 1
    # updates of the discriminator alone on the step's (detached) features, so it keeps up
    updates: int = 1


@dataclass(frozen=True)
class Human0Config:
    """A Human0 (or stock-pi0 baseline) model.

    ``projections``: ``human0`` = MLP state encoder over [state, mask] and an MLP action head at
    ``state_dim``/``action_dim`` (59, the human-centric space); ``pi0`` = pi0's own linear
    ``state_proj``/``action_in_proj``/``action_out_proj`` over vectors zero-padded to ``action_dim``
    (32 in pi0).
    """

    name: str
    vision: VisionSpec
    backbone: GemmaSpec
    expert: GemmaSpec
    projections: Literal["human0", "pi0"] = "human0"
    state_dim: int = layout.DIM
    action_dim: int = layout.DIM
    action_horizon: int = 50
    num_steps: int = 10  # Euler steps at inference
    max_token_len: int = 48
    # prompt tokenizer: "auto" = PaliGemma's from a checkpoint directory for the PaliGemma
    # vocabulary, byte-level for a small one; "word" = a word-level vocabulary built offline from
    # ``vocabulary`` plus (in training) the training tasks' words; "byte" = byte-level
    tokenizer: Literal["auto", "word", "byte"] = "auto"
    vocabulary: tuple[str, ...] = ()  # words (or whole instructions) the word-level vocabulary holds
    discriminator: DiscriminatorConfig = field(default_factory=DiscriminatorConfig)
    # pi0's time embedding periods
    min_period: float = 4e-3
    max_period: float = 4.0

    def __post_init__(self) -> None:
        if self.backbone.depth != self.expert.depth:
            raise ValueError(
                f"config {self.name}: backbone and expert depths differ (shared attention per layer)"
            )
        for f in ("num_heads", "num_kv_heads", "head_dim"):
            if getattr(self.backbone, f) != getattr(self.expert, f):
                raise ValueError(f"config {self.name}: backbone and expert {f} differ (shared attention)")
        if self.projections == "pi0" and self.discriminator.enabled:
            raise ValueError(f"config {self.name}: the pi0 baseline has no discriminator")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "config") -> Human0Config:
        """The inverse of :meth:`to_dict` (``innon.typed.build``): typed, nested. Unknown keys are
        errors with a suggestion (a typo must not silently become a default); a missing field
        raises ValueError naming it. ``discriminator`` is required although it has a default: a
        checkpoint's config without one must not silently get the default (enabled) one."""
        if isinstance(d, dict) and "discriminator" not in d:
            check_keys(d, [f.name for f in dataclasses.fields(cls)], where, ValueError)
            raise ValueError(f"{where}: missing field 'discriminator'")
        return typed.build(cls, d, where, error=ValueError)

    @classmethod
    def from_name(cls, name: str) -> Human0Config:
        """The registered config ``name`` (``innon.typed`` reads ``model: mini`` / ``--model mini``)."""
        return get_config(name)

    def replace(self, **overrides: Any) -> Human0Config:
        return dataclasses.replace(self, **overrides)


_SIGLIP_SO400M = VisionSpec()
_GEMMA_2B = GemmaSpec(width=2048, depth=18, mlp_dim=16384)
_GEMMA_300M = GemmaSpec(width=1024, depth=18, mlp_dim=4096, vocab_size=0)
_NO_DISC = DiscriminatorConfig(enabled=False)
# the tiny config's language backbone and action expert
_CPU_BACKBONE = GemmaSpec(
    width=256, depth=3, mlp_dim=512, num_heads=4, num_kv_heads=1, head_dim=32, vocab_size=512
)
_CPU_EXPERT = GemmaSpec(
    width=128, depth=3, mlp_dim=256, num_heads=4, num_kv_heads=1, head_dim=32, vocab_size=0
)

_REGISTRY: dict[str, Human0Config] = {
    "human0": Human0Config(name="human0", vision=_SIGLIP_SO400M, backbone=_GEMMA_2B, expert=_GEMMA_300M),
    "pi0": Human0Config(
        name="pi0",
        vision=_SIGLIP_SO400M,
        backbone=_GEMMA_2B,
        expert=_GEMMA_300M,
        projections="pi0",
        state_dim=32,
        action_dim=32,
        discriminator=_NO_DISC,
    ),
    # quick GPU runs: ~300M params, same topology
    "small": Human0Config(
        name="small",
        vision=VisionSpec(width=384, depth=12, mlp_dim=1536, num_heads=6, image_size=224, patch_size=16),
        backbone=GemmaSpec(width=1024, depth=12, mlp_dim=4096, num_heads=8, num_kv_heads=1, head_dim=128),
        expert=GemmaSpec(
            width=512, depth=12, mlp_dim=2048, num_heads=8, num_kv_heads=1, head_dim=128, vocab_size=0
        ),
        action_horizon=50,
        discriminator=DiscriminatorConfig(dim=256, num_heads=4, mlp_dim=256),
    ),
    # CPU tests and the demo: a few million params
    "tiny": Human0Config(
        name="tiny",
        vision=VisionSpec(width=128, depth=2, mlp_dim=256, num_heads=4, image_size=32, patch_size=8),
        backbone=_CPU_BACKBONE,
        expert=_CPU_EXPERT,
        action_horizon=10,
        max_token_len=16,
        tokenizer="word",
        discriminator=DiscriminatorConfig(dim=64, num_heads=4, mlp_dim=64),
    ),
    # the evaluation's quick preset on the CPU, sized by measurement (docs/MODEL.md): 128 px
    # images (a 6 cm object on the table ~10 px wide; 64 tokens of 16 px), two layers of width 128
    # in every tower (~2x the steps per second of three layers at 192/256 wide, which reached the
    # named object no more often on validation seeds), horizon 16 (30 Hz, replanning every 10
    # steps), word vocabulary from the training tasks
    "mini": Human0Config(
        name="mini",
        vision=VisionSpec(width=128, depth=2, mlp_dim=256, num_heads=4, image_size=128, patch_size=16),
        backbone=GemmaSpec(
            width=128, depth=2, mlp_dim=256, num_heads=4, num_kv_heads=1, head_dim=32, vocab_size=512
        ),
        expert=GemmaSpec(
            width=128, depth=2, mlp_dim=256, num_heads=4, num_kv_heads=1, head_dim=32, vocab_size=0
        ),
        action_horizon=16,
        max_token_len=16,
        tokenizer="word",
        discriminator=DiscriminatorConfig(dim=128, num_heads=4, mlp_dim=128),
    ),
}


def _pi0_twin(cfg: Human0Config) -> Human0Config:
    """The stock-pi0-projection baseline of a size: pi0's linear projections over vectors padded to
    32 (the training recipes set ``state_dim``/``action_dim`` to 59 for the unified space, which
    re-initialises them), no discriminator."""
    return cfg.replace(
        name=f"pi0-{cfg.name}", projections="pi0", state_dim=32, action_dim=32, discriminator=_NO_DISC
    )


for _base in ("mini", "tiny", "small"):
    _REGISTRY[f"pi0-{_base}"] = _pi0_twin(_REGISTRY[_base])


def list_configs() -> list[str]:
    return list(_REGISTRY)


def get_config(name: str, **overrides: Any) -> Human0Config:
    """A named config, optionally with top-level fields replaced (``get_config("tiny", action_horizon=4)``)."""
    if name not in _REGISTRY:
        raise KeyError(
            f"unknown model config {name!r}{suggest(name, _REGISTRY)}; known: {', '.join(_REGISTRY)}"
        )
    cfg = _REGISTRY[name]
    return cfg.replace(**overrides) if overrides else cfg
