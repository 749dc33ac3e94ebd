"""Initialise Human0 from a pi0 checkpoint in LeRobot's layout (``pi0_base``: model.safetensors + config.json).

LeRobot 0.6.1's ``PI0Policy`` state dict (read from lerobot/policies/pi0/modeling_pi0.py and
pi_gemma.py of that release), keys with or without the leading ``model.``:

- ``model.paligemma_with_expert.paligemma.model.vision_tower.vision_model.*``  -> ``vision_tower.*`` (SigLIP is
  flattened in transformers 5.27; LeRobot 0.6.1 runs transformers 5.5 where it is nested)
- ``model.paligemma_with_expert.paligemma.model.multi_modal_projector.linear.*`` -> ``vision_proj.*``
- ``model.paligemma_with_expert.paligemma.model.language_model.*``  -> ``language_model.*``
- ``model.paligemma_with_expert.paligemma.lm_head.weight``  -> tied embedding (used when embed_tokens is absent)
- ``model.paligemma_with_expert.gemma_expert.model.*``  -> ``action_expert.*``
- ``model.paligemma_with_expert.gemma_expert.lm_head.weight``  -> unused (the expert never decodes tokens)
- ``model.{state_proj,action_in_proj,action_out_proj,action_time_mlp_in,action_time_mlp_out}.*``

Projections whose size changed (59-d instead of 32-d) and Human0's own heads are re-initialised and
reported; any other shape mismatch, or a backbone/expert weight missing from the checkpoint, is an error.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch

from .config import Human0Config
from .tokenizer import TOKENIZER_FILE, PromptTokenizer

# (checkpoint prefix, our prefix); first match wins. The older transformers-4 PaliGemma layout is accepted too.
_PREFIXES = (
    ("paligemma_with_expert.paligemma.model.vision_tower.", "vision_tower."),
    ("paligemma_with_expert.paligemma.vision_tower.", "vision_tower."),
    ("paligemma_with_expert.paligemma.model.multi_modal_projector.linear.", "vision_proj."),
    ("paligemma_with_expert.paligemma.multi_modal_projector.linear.", "vision_proj."),
    ("paligemma_with_expert.paligemma.model.language_model.", "language_model."),
    ("paligemma_with_expert.paligemma.language_model.model.", "language_model."),
    ("paligemma_with_expert.gemma_expert.model.", "action_expert."),
    ("state_proj.", "state_proj."),
    ("action_in_proj.", "action_in_proj."),
    ("action_out_proj.", "action_out_proj."),
    ("action_time_mlp_in.", "action_time_mlp_in."),
    ("action_time_mlp_out.", "action_time_mlp_out."),
    ("time_mlp_in.", "action_time_mlp_in."),
    ("time_mlp_out.", "action_time_mlp_out."),
)
_LM_HEAD = (
    "paligemma_with_expert.paligemma.lm_head.weight",
    "paligemma_with_expert.paligemma.language_model.lm_head.weight",
)
_EMBED = "language_model.embed_tokens.weight"
_VISION_WRAPPED = "vision_tower.vision_model."
# our parameters that may legitimately be absent or differently sized: re-initialised
_REINIT_PREFIXES = (
    "state_proj.",
    "state_mlp.",
    "action_in_proj.",
    "action_out_proj.",
    "action_out_mlp.",
    "action_time_mlp_in.",
    "action_time_mlp_out.",
    "discriminator.",
)


class CheckpointError(ValueError):
    """A pi0 checkpoint that does not fit the requested config."""


@dataclass
class LoadReport:
    """What ``load_pi0_checkpoint`` did with each key."""

    path: str
    loaded: list[str] = field(default_factory=list)
    reinitialised: list[tuple[str, str]] = field(default_factory=list)  # (our key, reason)
    unexpected: list[str] = field(default_factory=list)  # checkpoint keys not used
    tokenizer: str | None = None
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        lines = [
            f"pi0 checkpoint {self.path}: {len(self.loaded)} tensors loaded, "
            f"{len(self.reinitialised)} re-initialised, {len(self.unexpected)} unexpected",
        ]
        lines += [f"  re-initialised {k}: {why}" for k, why in self.reinitialised]
        lines += [f"  unexpected {k}" for k in self.unexpected]
        lines.append(f"  tokenizer: {self.tokenizer or 'none found'}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "loaded": self.loaded,
            "reinitialised": [list(r) for r in self.reinitialised],
            "unexpected": self.unexpected,
            "tokenizer": self.tokenizer,
            "notes": self.notes,
        }


def map_key(key: str) -> str | None:
    """LeRobot/openpi pi0 key -> our key (None when the key has no counterpart)."""
    k = key[len("model.") :] if key.startswith("model.") else key
    for src, dst in _PREFIXES:
        if k.startswith(src):
            return dst + k[len(src) :]
    return None


def _strip(key: str) -> str:
    return key[len("model.") :] if key.startswith("model.") else key


def load_pi0_checkpoint(directory: str | Path, cfg: Human0Config):
    """-> (Human0 with pi0's backbone and expert, LoadReport)."""
    from safetensors.torch import load_file

    from .human0 import Human0

    d = Path(directory)
    weights = d / "model.safetensors"
    if not weights.is_file():
        raise FileNotFoundError(f"{weights}: no model.safetensors in the pi0 checkpoint directory {d}")
    report = LoadReport(path=str(d))
    cfg_file = d / "config.json"
    if cfg_file.is_file():
        meta = json.loads(cfg_file.read_text())
        if meta.get("type") not in (None, "pi0"):
            raise CheckpointError(f"{cfg_file}: policy type {meta.get('type')!r}, expected 'pi0'")
        if meta.get("chunk_size") not in (None, cfg.action_horizon):
            report.notes.append(
                f"checkpoint chunk_size {meta['chunk_size']} != config horizon {cfg.action_horizon}"
            )
    else:
        report.notes.append(f"{cfg_file} absent: layout assumed from the keys")

    tokenizer = None
    if (d / TOKENIZER_FILE).is_file():
        tokenizer = PromptTokenizer.from_dir(d, cfg.max_token_len)
        report.tokenizer = str(d / TOKENIZER_FILE)
    model = Human0(cfg, tokenizer=tokenizer)
    ours = model.state_dict()
    ckpt = load_file(str(weights))

    new_state: dict[str, torch.Tensor] = {}
    mismatches: list[str] = []
    lm_head_key, lm_head = None, None
    for key, value in ckpt.items():
        if _strip(key) in _LM_HEAD:
            lm_head_key, lm_head = key, value
            continue
        target = map_key(key)
        if target is not None and target not in ours and target.startswith(_VISION_WRAPPED):
            # transformers < 5.x nests SigLIP under .vision_model; newer releases flatten it
            target = "vision_tower." + target[len(_VISION_WRAPPED) :]
        if target is None or target not in ours:
            report.unexpected.append(key)
            continue
        want = ours[target]
        if tuple(value.shape) != tuple(want.shape):
            if target.startswith(_REINIT_PREFIXES):
                report.reinitialised.append(
                    (target, f"size changed: checkpoint {tuple(value.shape)}, model {tuple(want.shape)}")
                )
                continue
            mismatches.append(f"{key}: checkpoint {tuple(value.shape)} vs model {target} {tuple(want.shape)}")
            continue
        new_state[target] = value.to(want.dtype)
    if lm_head is not None:
        if _EMBED not in new_state and tuple(lm_head.shape) == tuple(ours[_EMBED].shape):
            new_state[_EMBED] = lm_head.to(ours[_EMBED].dtype)  # PaliGemma ties lm_head and embeddings
            report.notes.append(f"language embedding taken from the tied {lm_head_key}")
        else:
            report.unexpected.append(lm_head_key)
    # a projection is re-initialised as a whole: no pi0 bias beside a fresh weight
    resized = {k.rsplit(".", 1)[0] for k, _ in report.reinitialised}
    for key in [k for k in new_state if k.rsplit(".", 1)[0] in resized]:
        del new_state[key]
        report.reinitialised.append((key, "its module's weight changed size"))
    if mismatches:
        raise CheckpointError(
            f"{weights}: shape mismatch outside the re-initialisable projections:\n  "
            + "\n  ".join(mismatches)
        )
    reinit_keys = {k for k, _ in report.reinitialised}
    missing = []
    for key in ours:
        if key in new_state or key in reinit_keys:
            continue
        if key.startswith(_REINIT_PREFIXES):
            report.reinitialised.append((key, "not in the pi0 checkpoint (Human0's own layer)"))
        else:
            missing.append(key)
    if missing:
        raise CheckpointError(
            f"{weights}: {len(missing)} backbone/expert tensors missing from the checkpoint, e.g. {missing[:5]}"
        )
    model.load_state_dict(new_state, strict=False)
    report.loaded = sorted(new_state)
    return model, report
