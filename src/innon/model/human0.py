"""Human0: pi0's mixture of transformers on the 59-d human-centric space, with an embodiment discriminator.

Token streams (pi0): prefix = [SigLIP tokens of every camera, language tokens], processed by the
Gemma backbone; suffix = [state token, H action tokens], processed by the action expert. Per layer
each stream has its own norms, q/k/v/o and MLP; attention runs once over the concatenated streams.

Time convention (pi0's, kept so that pi0 weights load): t = 1 is noise, t = 0 is data,
``x_t = t * noise + (1 - t) * action`` and the network regresses ``v = noise - action``; sampling
integrates from t = 1 to 0 with ``dt = -1/num_steps``. The paper's equation (``a_t = (1-t') u + t' a``,
target ``a - u``) is the same with ``t' = 1 - t`` and the sign of the velocity flipped.

The model sees normalised state/action vectors: normalisation lives in the data pipeline.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from transformers import GemmaConfig, GemmaModel, SiglipVisionConfig, SiglipVisionModel
from transformers.models.gemma.modeling_gemma import apply_rotary_pos_emb, repeat_kv

from innon.atomic import atomic_target
from innon.space import keys as K
from innon.space.images import canvas_to_model, resize_with_pad  # within one 8-bit level of the loader's

from .config import Human0Config
from .discriminator import EmbodimentDiscriminator, embodiment_loss, grad_reverse, grl_coefficient
from .tokenizer import Overflow, PromptTokenizer, byte_tokenizer, word_tokenizer

# openpi's additive mask value (finite, so fully masked rows of padded queries give no NaN)
MASK_VALUE = -2.3819763e38
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
FORMAT = "innon.human0/1"
PALIGEMMA_VOCAB = 257152


def _gemma_config(spec, dtype=torch.float32) -> GemmaConfig:
    return GemmaConfig(
        vocab_size=max(spec.vocab_size, 1),
        hidden_size=spec.width,
        intermediate_size=spec.mlp_dim,
        num_hidden_layers=spec.depth,
        num_attention_heads=spec.num_heads,
        num_key_value_heads=spec.num_kv_heads,
        head_dim=spec.head_dim,
        hidden_activation="gelu_pytorch_tanh",
        hidden_act="gelu_pytorch_tanh",
        rms_norm_eps=spec.rms_norm_eps,
        rope_parameters={"rope_type": "default", "rope_theta": spec.rope_theta},
        max_position_embeddings=8192,
        pad_token_id=0,
        bos_token_id=None,
        eos_token_id=None,
    )


def sincos_time_embedding(time: torch.Tensor, dim: int, min_period: float, max_period: float) -> torch.Tensor:
    """pi0's sine-cosine embedding of t (B,) -> (B, dim), periods geometric from min to max, in float64."""
    if dim % 2:
        raise ValueError(f"time embedding width {dim} must be even")
    dtype = torch.float32 if time.device.type == "mps" else torch.float64
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=dtype, device=time.device)
    period = min_period * (max_period / min_period) ** fraction
    x = (2 * math.pi / period)[None, :] * time[:, None].to(dtype)
    return torch.cat([torch.sin(x), torch.cos(x)], dim=1)


def make_attention_mask(pad: torch.Tensor, ar: torch.Tensor) -> torch.Tensor:
    """(B, N, N) bool: i attends j iff cumsum(ar)[j] <= cumsum(ar)[i] and both are valid (big_vision)."""
    cum = torch.cumsum(ar.to(torch.int32), dim=1)
    return (cum[:, None, :] <= cum[:, :, None]) & pad[:, None, :] & pad[:, :, None]


@dataclass
class PrefixCache:
    """Per-layer keys/values (after RoPE) of the prefix, computed once per observation."""

    keys: list[torch.Tensor] = field(default_factory=list)
    values: list[torch.Tensor] = field(default_factory=list)
    pad: torch.Tensor | None = None  # (B, Lp) valid prefix tokens


def shared_layer(
    layers: tuple[nn.Module, nn.Module],
    streams: list[torch.Tensor | None],
    bias: torch.Tensor,
    cos: torch.Tensor,
    sin: torch.Tensor,
    cache_k: torch.Tensor | None,
    cache_v: torch.Tensor | None,
    attention: str,
) -> tuple[list[torch.Tensor | None], torch.Tensor, torch.Tensor]:
    """One layer of both streams with their shared attention -> (new streams, this layer's keys and
    values after RoPE, before the cache's are prepended: what a prefix cache stores).

    A module-level function of the two Gemma layers (not of a layer index), so ``torch.compile``
    traces it once for all layers (see ``Human0.compile_layers``)."""
    qs, ks, vs = [], [], []
    for x, layer in zip(streams, layers):
        if x is None:
            continue
        attn = layer.self_attn
        h = layer.input_layernorm(x)
        shape = (*h.shape[:-1], -1, attn.head_dim)
        qs.append(attn.q_proj(h).view(shape).transpose(1, 2))
        ks.append(attn.k_proj(h).view(shape).transpose(1, 2))
        vs.append(attn.v_proj(h).view(shape).transpose(1, 2))
    q, k, v = torch.cat(qs, 2), torch.cat(ks, 2), torch.cat(vs, 2)
    q, k = apply_rotary_pos_emb(q, k, cos, sin)
    new_k, new_v = k, v
    if cache_k is not None:
        k = torch.cat([cache_k.to(k.dtype), k], dim=2)
        v = torch.cat([cache_v.to(v.dtype), v], dim=2)
    attn0 = layers[0].self_attn
    # the single KV head repeated over the query heads (a copy; every fused kernel takes it)
    k = repeat_kv(k, attn0.num_key_value_groups)
    v = repeat_kv(v, attn0.num_key_value_groups)
    if attention == "sdpa":
        # the additive mask in the queries' dtype; finite, so a padded query's fully masked row
        # gives a uniform softmax (no NaN), as pi0's eager attention does
        mask = bias if bias.dtype == q.dtype else bias.clamp_min(torch.finfo(q.dtype).min).to(q.dtype)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, scale=attn0.scaling)
    else:
        # softmax in float32 as pi0's eager attention
        scores = torch.matmul(q, k.transpose(2, 3)).float() * attn0.scaling + bias
        probs = torch.softmax(scores, dim=-1).to(v.dtype)
        out = torch.matmul(probs, v)
    out = out.transpose(1, 2)
    out = out.reshape(*out.shape[:2], -1)
    new, start = [], 0
    for x, layer in zip(streams, layers):
        if x is None:
            new.append(None)
            continue
        part = out[:, start : start + x.shape[1]].to(layer.self_attn.o_proj.weight.dtype)
        start += x.shape[1]
        x = x + layer.self_attn.o_proj(part)
        x = x + layer.mlp(layer.post_attention_layernorm(x))
        new.append(x)
    return new, new_k, new_v


ATTENTION = ("sdpa", "eager")


class Human0(nn.Module):
    """See the module docstring. Build with ``Human0(get_config("tiny"))``.

    ``attention``: ``sdpa`` (default) runs the shared attention through
    ``torch.nn.functional.scaled_dot_product_attention`` (fused kernels: memory-efficient / cuDNN on
    CUDA, flash on the CPU); ``eager`` is pi0's own matmul-softmax-matmul with the softmax in float32.
    They agree to float rounding (tests/model/test_fast.py); a runtime choice, not saved.
    """

    def __init__(
        self, cfg: Human0Config, tokenizer: PromptTokenizer | None = None, attention: str = "sdpa"
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.set_attention(attention)
        self._layer_fn = shared_layer  # compile_layers() swaps in a compiled one
        v, b, e = cfg.vision, cfg.backbone, cfg.expert
        self.vision_tower = SiglipVisionModel(
            SiglipVisionConfig(
                hidden_size=v.width,
                intermediate_size=v.mlp_dim,
                num_hidden_layers=v.depth,
                num_attention_heads=v.num_heads,
                image_size=v.image_size,
                patch_size=v.patch_size,
                hidden_act="gelu_pytorch_tanh",
                layer_norm_eps=1e-6,
                vision_use_head=False,
            )
        )
        self.vision_proj = nn.Linear(v.width, b.width)  # PaliGemma's multi_modal_projector.linear
        self.language_model = GemmaModel(_gemma_config(b))
        self.action_expert = GemmaModel(_gemma_config(e))
        self.action_expert.embed_tokens = None  # the expert reads embeddings, never token ids
        w = e.width
        if cfg.projections == "pi0":
            self.state_proj = nn.Linear(cfg.state_dim, w)
            self.action_in_proj = nn.Linear(cfg.action_dim, w)
            self.action_out_proj = nn.Linear(w, cfg.action_dim)
        else:
            # [state * mask, mask] so the encoder can tell an invalid slot from a zero value
            self.state_mlp = nn.Sequential(nn.Linear(2 * cfg.state_dim, w), nn.SiLU(), nn.Linear(w, w))
            self.action_in_proj = nn.Linear(cfg.action_dim, w)
            self.action_out_mlp = nn.Sequential(nn.Linear(w, w), nn.SiLU(), nn.Linear(w, cfg.action_dim))
        self.action_time_mlp_in = nn.Linear(2 * w, w)
        self.action_time_mlp_out = nn.Linear(w, w)
        self.discriminator = (
            EmbodimentDiscriminator(cfg.discriminator, visual_width=b.width, state_width=w)
            if cfg.discriminator.enabled
            else None
        )
        if tokenizer is None:
            tokenizer = default_tokenizer(cfg)
        self.tokenizer = tokenizer
        self.gradient_checkpointing = False
        self._grl_step: int | None = None
        self._grl_total: int | None = None

    @torch.no_grad()
    def reset_non_persistent_buffers(self) -> None:
        """Recompute the buffers a state dict does not hold (RoPE frequencies, positions, embedding scale).

        Needed after building on the meta device and ``to_empty`` (e.g. FSDP2 or fast checkpoint loads).
        """
        emb = self.vision_tower.embeddings
        emb.position_ids.copy_(torch.arange(emb.position_ids.shape[-1], device=emb.position_ids.device)[None])
        et = self.language_model.embed_tokens
        et.embed_scale.fill_(et.scalar_embed_scale)
        for gm in (self.language_model, self.action_expert):
            rot = gm.rotary_emb
            inv_freq, _ = rot.compute_default_rope_parameters(rot.config)
            rot.inv_freq.copy_(inv_freq)
            rot.original_inv_freq.copy_(inv_freq)

    def set_attention(self, impl: str) -> Human0:
        """``sdpa`` or ``eager`` (see the class docstring)."""
        if impl not in ATTENTION:
            raise ValueError(f"attention {impl!r}: expected one of {ATTENTION}")
        self.attention = impl
        return self

    # ------------------------------------------------------------------ small helpers
    @property
    def dtype(self) -> torch.dtype:
        return self.action_time_mlp_in.weight.dtype

    @property
    def device(self) -> torch.device:
        return self.action_time_mlp_in.weight.device

    def tokenize(self, texts, overflow: Overflow = "error") -> tuple[torch.Tensor, torch.Tensor]:
        """Prompts -> (tokens (B, L), mask (B, L)) with this model's tokenizer.

        A prompt longer than ``max_token_len`` raises :class:`PromptTooLongError` (a ValueError;
        serving answers it as a bad request), or with ``overflow="warn"`` (training) warns once per
        distinct prompt and is truncated.
        """
        if self.tokenizer is None:
            raise RuntimeError(
                f"model {self.cfg.name} has no tokenizer: load one with PromptTokenizer.from_dir(checkpoint_dir)"
            )
        return self.tokenizer(texts, overflow=overflow)

    def fit_vocabulary(self, texts) -> list[str]:
        """Add the words of ``texts`` (e.g. the training tasks) to a word-level tokenizer; -> the new words.

        Existing ids keep their meaning; the vocabulary must fit the embedding table
        (``backbone.vocab_size``). Other tokenizers are left alone (returns []).
        """
        if self.tokenizer is None or not self.tokenizer.is_word_level:
            return []
        self.tokenizer, new = self.tokenizer.extend(texts, capacity=self.cfg.backbone.vocab_size)
        return new

    def gradient_checkpointing_enable(self, enabled: bool = True) -> None:
        """Recompute each shared-attention layer (and SigLIP's layers) in the backward pass."""
        self.gradient_checkpointing = enabled
        if enabled:
            self.vision_tower.activation_checkpointing_enable(
                activation_checkpointing_kwargs={"use_reentrant": False}
            )
        else:
            self.vision_tower.activation_checkpointing_disable()

    def set_step(self, step: int | None, total_steps: int | None = None) -> None:
        """Training step (and the run's steps), for the GRL coefficient's ramp (``grl_schedule``)."""
        self._grl_step = step
        self._grl_total = total_steps

    @property
    def grl_coef(self) -> float:
        return grl_coefficient(self.cfg.discriminator, self._grl_step, self._grl_total)

    def _pad_vec(self, x: torch.Tensor, dim: int, what: str) -> torch.Tensor:
        if x.shape[-1] > dim:
            raise ValueError(
                f"{what}: width {x.shape[-1]} exceeds the model's {dim} (config {self.cfg.name})"
            )
        return F.pad(x, (0, dim - x.shape[-1])) if x.shape[-1] < dim else x

    # ------------------------------------------------------------------ embeddings
    def embed_images(self, images: torch.Tensor) -> torch.Tensor:
        """(B, N, 3, H, W) in [-1, 1] (or the loader's uint8 canvases, scaled here on the device)
        -> projected SigLIP tokens (B, N * T, backbone width)."""
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"images: expected (B, ncam, 3, H, W), got {tuple(images.shape)}")
        bsz, ncam = images.shape[:2]
        s = self.cfg.vision.image_size
        flat = resize_with_pad(canvas_to_model(images.flatten(0, 1), self.vision_proj.weight.dtype), s, s)
        feats = self.vision_tower(pixel_values=flat).last_hidden_state
        tokens = self.vision_proj(feats)
        return tokens.reshape(bsz, ncam * tokens.shape[1], tokens.shape[2])

    def embed_prefix(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (embeddings (B, Lp, Wb), valid (B, Lp), visual tokens (B, Nv, Wb), visual valid (B, Nv))."""
        images, image_masks = batch[K.IMAGES], batch[K.IMAGE_MASKS].bool()
        visual = self.embed_images(images)
        per_cam = visual.shape[1] // images.shape[1]
        visual_valid = image_masks.repeat_interleave(per_cam, dim=1)
        # transformers' Gemma embedding already multiplies by sqrt(width), as pi0 does
        lang = self.language_model.embed_tokens(batch[K.TOKENS]).to(visual.dtype)
        emb = torch.cat([visual, lang], dim=1)
        pad = torch.cat([visual_valid, batch[K.TOKEN_MASK].bool()], dim=1)
        return emb, pad, visual, visual_valid

    def embed_state(self, state: torch.Tensor, state_mask: torch.Tensor | None) -> torch.Tensor:
        """The state latent (B, expert width): the state token's input embedding."""
        if self.cfg.projections == "pi0":
            state = self._pad_vec(state, self.cfg.state_dim, "state")
            if state_mask is not None:  # pi0 has no mask input: invalid slots read as 0
                state = state * self._pad_vec(state_mask, self.cfg.state_dim, "state_mask").to(state.dtype)
            return self.state_proj(state.to(self.dtype))
        if state.shape[-1] != self.cfg.state_dim:
            raise ValueError(f"state: width {state.shape[-1]}, expected {self.cfg.state_dim}")
        m = torch.ones_like(state) if state_mask is None else state_mask.to(state.dtype)
        return self.state_mlp(torch.cat([state * m, m], dim=-1).to(self.dtype))

    def embed_suffix(self, state_latent: torch.Tensor, x_t: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        """[state token, H action tokens] (B, 1 + H, expert width)."""
        w = self.cfg.expert.width
        temb = sincos_time_embedding(time, w, self.cfg.min_period, self.cfg.max_period).to(self.dtype)
        a = self.action_in_proj(x_t.to(self.dtype))
        h = torch.cat([a, temb[:, None, :].expand_as(a)], dim=2)
        h = self.action_time_mlp_out(F.silu(self.action_time_mlp_in(h)))
        return torch.cat([state_latent[:, None, :], h], dim=1)

    def project_actions(self, suffix_out: torch.Tensor) -> torch.Tensor:
        h = suffix_out[:, 1:]
        return self.action_out_proj(h) if self.cfg.projections == "pi0" else self.action_out_mlp(h)

    # ------------------------------------------------------------------ shared-attention transformer
    def _layer(
        self,
        idx: int,
        streams: list[torch.Tensor | None],
        bias: torch.Tensor,
        cos: torch.Tensor,
        sin: torch.Tensor,
        cache: PrefixCache | None,
        store: PrefixCache | None,
    ) -> list[torch.Tensor | None]:
        layers = (self.language_model.layers[idx], self.action_expert.layers[idx])
        ck, cv = (cache.keys[idx], cache.values[idx]) if cache is not None else (None, None)
        new, k, v = self._layer_fn(layers, streams, bias, cos, sin, ck, cv, self.attention)
        if store is not None:
            store.keys.append(k)
            store.values.append(v)
        return new

    def compile_layers(self, **compile_kw) -> Human0:
        """``torch.compile`` the shared-attention layer (regional compilation: the layer modules are
        arguments, so one graph serves every layer of a depth; a graph per stream pattern: training,
        prefix cache, cached step). Training and sampling both use it; ``compile_kw`` go to
        ``torch.compile`` (e.g. ``backend="aot_eager"``, ``mode="max-autotune"``)."""
        self._layer_fn = torch.compile(shared_layer, dynamic=False, **compile_kw)
        return self

    def transformer(
        self,
        prefix: torch.Tensor | None,
        suffix: torch.Tensor | None,
        mask: torch.Tensor,
        positions: torch.Tensor,
        cache: PrefixCache | None = None,
        store: PrefixCache | None = None,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Run both streams through every layer. ``mask`` (B, Lq, Lk) bool; keys = cache + queries."""
        streams = [prefix, suffix]
        ref = prefix if prefix is not None else suffix
        cos, sin = self.language_model.rotary_emb(ref, positions)
        bias = torch.where(mask[:, None], 0.0, MASK_VALUE).to(torch.float32)
        for idx in range(self.cfg.backbone.depth):
            if self.gradient_checkpointing and self.training and store is None:
                streams = torch.utils.checkpoint.checkpoint(
                    self._layer, idx, streams, bias, cos, sin, cache, None, use_reentrant=False
                )
            else:
                streams = self._layer(idx, streams, bias, cos, sin, cache, store)
        p, s = streams
        p = self.language_model.norm(p) if p is not None else None
        s = self.action_expert.norm(s) if s is not None else None
        return p, s

    # ------------------------------------------------------------------ masks
    def _suffix_ar(self, bsz: int, device) -> torch.Tensor:
        h = self.cfg.action_horizon
        ar = torch.zeros(bsz, 1 + h, dtype=torch.bool, device=device)
        ar[:, :2] = True  # state token starts a block; the action tokens start the next one
        return ar

    def attention_mask(self, prefix_pad: torch.Tensor) -> torch.Tensor:
        """The full (B, Lp + 1 + H, Lp + 1 + H) bool mask of pi0 for a given prefix validity."""
        bsz = prefix_pad.shape[0]
        suffix_pad = torch.ones(bsz, 1 + self.cfg.action_horizon, dtype=torch.bool, device=prefix_pad.device)
        pad = torch.cat([prefix_pad, suffix_pad], dim=1)
        ar = torch.cat([torch.zeros_like(prefix_pad), self._suffix_ar(bsz, prefix_pad.device)], dim=1)
        return make_attention_mask(pad, ar)

    # ------------------------------------------------------------------ velocity field
    def velocity(
        self,
        prefix: torch.Tensor,
        prefix_pad: torch.Tensor,
        state_latent: torch.Tensor,
        x_t: torch.Tensor,
        time: torch.Tensor,
        cache: PrefixCache | None = None,
    ) -> torch.Tensor:
        """v(x_t, t) (B, H, action_dim); with ``cache`` the prefix is not recomputed."""
        suffix = self.embed_suffix(state_latent, x_t, time)
        bsz, ls = suffix.shape[:2]
        if cache is None:
            mask = self.attention_mask(prefix_pad)
            positions = torch.cumsum(torch.cat([prefix_pad, prefix_pad.new_ones(bsz, ls)], 1), 1) - 1
            _, out = self.transformer(prefix, suffix, mask, positions)
        else:
            suffix_pad = torch.ones(bsz, ls, dtype=torch.bool, device=suffix.device)
            m_suffix = make_attention_mask(suffix_pad, self._suffix_ar(bsz, suffix.device))
            m_prefix = cache.pad[:, None, :].expand(bsz, ls, cache.pad.shape[1])
            mask = torch.cat([m_prefix, m_suffix], dim=2)
            positions = cache.pad.sum(-1, keepdim=True) + torch.cumsum(suffix_pad, 1) - 1
            _, out = self.transformer(None, suffix, mask, positions, cache=cache)
        return self.project_actions(out).float()

    def prefix_cache(self, prefix: torch.Tensor, prefix_pad: torch.Tensor) -> PrefixCache:
        cache = PrefixCache(pad=prefix_pad)
        mask = make_attention_mask(prefix_pad, torch.zeros_like(prefix_pad))
        positions = torch.cumsum(prefix_pad, 1) - 1
        self.transformer(prefix, None, mask, positions, store=cache)
        return cache

    # ------------------------------------------------------------------ public API
    def _targets(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        actions, mask = batch[K.ACTIONS], batch.get(K.ACTION_MASK)
        if mask is None:
            mask = torch.ones_like(actions, dtype=torch.bool)
        if actions.shape[1] != self.cfg.action_horizon:
            raise ValueError(
                f"actions: horizon {actions.shape[1]}, config {self.cfg.name} has {self.cfg.action_horizon}"
            )
        actions = self._pad_vec(actions.float(), self.cfg.action_dim, "actions")
        mask = self._pad_vec(mask.bool(), self.cfg.action_dim, "action_mask")
        # invalid slots and padded steps are zeroed so their values cannot reach the valid outputs
        return actions * mask, mask

    def compute_loss(
        self,
        batch: dict,
        noise: torch.Tensor | None = None,
        time: torch.Tensor | None = None,
        keep_disc_inputs: bool = False,
    ) -> dict[str, torch.Tensor]:
        """Training loss: ``loss = fm_loss + lambda * disc_loss``.

        With a discriminator also ``disc_loss`` (the paper's L_D, per-class means summed),
        ``disc_acc``, ``disc_bal_acc`` (balanced accuracy), ``disc_chance`` (L_D at D = 0.5: ln 2
        per class present), ``grl_coef`` and ``disc_logits``; without one none of these keys exist
        (a model without a discriminator has no discriminator accuracy, not an accuracy of 0).
        ``disc_loss_human`` / ``disc_loss_robot`` are L_D's two class terms (the trainer re-weighs
        them by each micro-batch's share of the class, so accumulation gives the big-batch L_D).
        ``keep_disc_inputs``: also return ``disc_inputs`` = the discriminator's inputs, detached
        (visual, visual_valid, state_latent), for extra discriminator-only updates.
        """
        actions, mask = self._targets(batch)
        bsz = actions.shape[0]
        if noise is None:
            noise = torch.randn_like(actions)
        if time is None:
            beta = torch.distributions.Beta(torch.tensor(1.5), torch.tensor(1.0))
            time = (beta.sample((bsz,)) * 0.999 + 0.001).to(actions.device)
        t = time.float()[:, None, None]
        x_t = t * noise + (1 - t) * actions
        u_t = noise - actions
        prefix, prefix_pad, visual, visual_valid = self.embed_prefix(batch)
        state_latent = self.embed_state(batch[K.STATE], batch.get(K.STATE_MASK))
        v_t = self.velocity(prefix, prefix_pad, state_latent, x_t, time.float())
        w = mask.float()
        fm = ((v_t - u_t) ** 2 * w).sum() / w.sum().clamp_min(1.0)
        out: dict = {"fm_loss": fm}
        if self.discriminator is None:
            out["loss"] = fm
            return out
        if K.IS_HUMAN not in batch:
            raise KeyError(
                f"batch has no 'is_human' (B,) labels, needed by config {self.cfg.name}'s discriminator"
            )
        logits = self.discriminate(visual, visual_valid, state_latent)
        d = embodiment_loss(logits, batch[K.IS_HUMAN])
        out.update(
            disc_loss=d["loss"],
            disc_loss_human=d["loss_human"],
            disc_loss_robot=d["loss_robot"],
            disc_acc=d["acc"].detach(),
            disc_bal_acc=d["balanced_acc"].detach(),
            disc_chance=d["chance"],
            grl_coef=fm.new_tensor(self.grl_coef),
            disc_logits=logits.detach(),
        )
        if keep_disc_inputs:
            out["disc_inputs"] = (visual.detach(), visual_valid, state_latent.detach())
        out["loss"] = fm + self.cfg.discriminator.loss_weight * d["loss"]
        return out

    def discriminator_loss(self, disc_inputs: tuple, is_human: torch.Tensor) -> torch.Tensor:
        """L_D of the discriminator alone on (detached) inputs from ``compute_loss(keep_disc_inputs=True)``.

        Its gradient reaches only the discriminator's parameters: the extra discriminator updates.
        """
        if self.discriminator is None:
            raise RuntimeError(f"config {self.cfg.name} has no discriminator")
        visual, visual_valid, state_latent = disc_inputs
        return embodiment_loss(self.discriminator(visual, visual_valid, state_latent), is_human)["loss"]

    def discriminate(self, visual: torch.Tensor, visual_valid: torch.Tensor, state_latent: torch.Tensor):
        """Discriminator logits behind the GRL (identity forward, gradient * -coef backward)."""
        if self.discriminator is None:
            raise RuntimeError(f"config {self.cfg.name} has no discriminator")
        c = self.grl_coef
        return self.discriminator(grad_reverse(visual, c), visual_valid, grad_reverse(state_latent, c))

    @torch.no_grad()
    def sample_actions(
        self,
        batch: dict,
        noise: torch.Tensor | None = None,
        num_steps: int | None = None,
        use_cache: bool = True,
    ) -> torch.Tensor:
        """Euler integration from t = 1 (noise) to t = 0; -> (B, H, action_dim), normalised space."""
        num_steps = num_steps or self.cfg.num_steps
        prefix, prefix_pad, _, _ = self.embed_prefix(batch)
        bsz = prefix.shape[0]
        state_latent = self.embed_state(batch[K.STATE], batch.get(K.STATE_MASK))
        if noise is None:
            noise = torch.randn(bsz, self.cfg.action_horizon, self.cfg.action_dim, device=prefix.device)
        cache = self.prefix_cache(prefix, prefix_pad) if use_cache else None
        dt = -1.0 / num_steps
        x = noise.float()
        for step in range(num_steps):
            time = torch.full((bsz,), 1.0 + step * dt, dtype=torch.float32, device=x.device)
            x = x + dt * self.velocity(prefix, prefix_pad, state_latent, x, time, cache=cache)
        return x

    def extract_features(self, batch: dict) -> dict[str, torch.Tensor]:
        """Intermediate features for the linear probe.

        ``visual`` (B, Nv, Wb) projected SigLIP tokens and ``visual_mask`` (B, Nv): the
        discriminator's visual input; ``state_latent`` (B, We): the state token's input (the
        discriminator's state input); ``state_token`` (B, We): the state token after the last expert
        layer (it sees only the prefix and itself, so no actions are needed).
        """
        prefix, prefix_pad, visual, visual_valid = self.embed_prefix(batch)
        state_latent = self.embed_state(batch[K.STATE], batch.get(K.STATE_MASK))
        bsz = prefix.shape[0]
        suffix = state_latent[:, None]
        pad = torch.cat([prefix_pad, prefix_pad.new_ones(bsz, 1)], 1)
        ar = torch.cat([torch.zeros_like(prefix_pad), prefix_pad.new_ones(bsz, 1)], 1)
        _, out = self.transformer(prefix, suffix, make_attention_mask(pad, ar), torch.cumsum(pad, 1) - 1)
        return {
            "visual": visual,
            "visual_mask": visual_valid,
            "state_latent": state_latent,
            "state_token": out[:, 0],
        }

    # ------------------------------------------------------------------ persistence
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write config.json + model.safetensors (+ tokenizer.json), each atomically."""
        from safetensors.torch import save_file

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        tensors = {k: t.detach().contiguous().cpu() for k, t in self.state_dict().items()}
        meta = {"format": FORMAT, "config": self.cfg.to_dict()}
        _atomic_write(d / WEIGHTS_FILE, lambda p: save_file(tensors, p, metadata={"format": FORMAT}))
        _atomic_write(
            d / CONFIG_FILE, lambda p: Path(p).write_text(json.dumps(meta, indent=2, sort_keys=True))
        )
        if self.tokenizer is not None:
            _atomic_write(d / "tokenizer.json", lambda p: self.tokenizer.tokenizer.save(p))
            _atomic_write(
                d / "tokenizer_config.json",
                lambda p: Path(p).write_text(
                    json.dumps(
                        {
                            "max_len": self.tokenizer.max_len,
                            "bos_id": self.tokenizer.bos_id,
                            "pad_id": self.tokenizer.pad_id,
                        }
                    )
                ),
            )
        return d

    @classmethod
    def from_pretrained(cls, directory: str | Path, map_location: str | torch.device = "cpu") -> Human0:
        # every file problem is a ModelFileError (a UserError) naming the file and the field
        from .files import ModelFileError, load_safetensors, load_tokenizer, read_config, read_json

        d = Path(directory)
        cfg_path = d / CONFIG_FILE
        if not cfg_path.is_file():
            raise ModelFileError(
                f"{cfg_path}: no Human0 config (expected {CONFIG_FILE} from save_pretrained)"
            )
        meta = read_json(cfg_path)
        if meta.get("format") != FORMAT:
            raise ModelFileError(
                f"{cfg_path}: format {meta.get('format')!r} is not {FORMAT!r} "
                "(a LeRobot/openpi pi0 directory loads with Human0.from_pi0_checkpoint)"
            )
        cfg = read_config(cfg_path, meta)
        tokenizer = None
        if (d / "tokenizer.json").is_file():
            tc_path = d / "tokenizer_config.json"
            tc = read_json(tc_path)
            for key in ("max_len", "bos_id", "pad_id"):
                if not isinstance(tc.get(key), int):
                    raise ModelFileError(
                        f"{tc_path}: field {key!r}: expected an integer, got {tc.get(key)!r}"
                    )
            tokenizer = PromptTokenizer(
                load_tokenizer(d / "tokenizer.json"), tc["max_len"], tc["bos_id"], tc["pad_id"]
            )
        model = cls(cfg, tokenizer=tokenizer)
        state = load_safetensors(d / WEIGHTS_FILE, device=str(map_location))
        missing, unexpected = model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise ModelFileError(
                f"{d / WEIGHTS_FILE}: missing keys {missing[:5]}, unexpected keys {unexpected[:5]}"
            )
        return model

    @classmethod
    def from_pi0_checkpoint(cls, directory: str | Path, cfg: Human0Config):
        """Initialise from LeRobot's ``pi0_base`` layout; returns ``(model, LoadReport)``. See ``pi0_weights``."""
        from .pi0_weights import load_pi0_checkpoint

        return load_pi0_checkpoint(directory, cfg)


def default_tokenizer(cfg: Human0Config) -> PromptTokenizer | None:
    """The tokenizer a config builds offline (None: PaliGemma's, loaded from a checkpoint directory)."""
    rows = cfg.backbone.vocab_size
    if cfg.tokenizer == "word":
        return word_tokenizer(cfg.vocabulary, cfg.max_token_len, capacity=rows)
    if cfg.tokenizer == "byte" or (cfg.tokenizer == "auto" and 260 <= rows < PALIGEMMA_VOCAB):
        return byte_tokenizer(cfg.max_token_len)
    return None


def _atomic_write(path: Path, write) -> None:
    with atomic_target(path) as tmp:
        write(str(tmp))
