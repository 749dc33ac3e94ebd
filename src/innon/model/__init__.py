"""Human0: a pi0-style flow-matching policy on the human-centric space with an embodiment discriminator.

Public API::

    from innon.model import Human0, get_config
    model = Human0(get_config("tiny"))
    out = model.compute_loss(batch)            # loss, fm_loss, disc_loss, disc_acc
    actions = model.sample_actions(batch)      # (B, H, 59), normalised space

See docs/MODEL.md.
"""

from .config import DiscriminatorConfig, GemmaSpec, Human0Config, VisionSpec, get_config, list_configs
from .human0 import Human0, PrefixCache, make_attention_mask, sincos_time_embedding
from .pi0_weights import LoadReport, load_pi0_checkpoint
from .tokenizer import PromptTokenizer, byte_tokenizer

__all__ = [
    "DiscriminatorConfig",
    "GemmaSpec",
    "Human0",
    "Human0Config",
    "LoadReport",
    "PrefixCache",
    "PromptTokenizer",
    "VisionSpec",
    "byte_tokenizer",
    "get_config",
    "list_configs",
    "load_pi0_checkpoint",
    "make_attention_mask",
    "sincos_time_embedding",
]
