"""Human0: a pi0-style flow-matching policy on the human-centric space with an embodiment discriminator.

Public API::

    from innon.model import Human0, Policy, get_config
    model = Human0(get_config("tiny"))
    out = model.compute_loss(batch)            # loss, fm_loss (+ disc_loss, disc_acc, ... with a discriminator)
    actions = model.sample_actions(batch)      # (B, H, 59), normalised space
    isinstance(model, Policy)                  # the protocol innon.train asks of a model

The batch's keys are `innon.space.keys` (IMAGES, TOKENS, STATE, ACTIONS, ...).

See docs/MODEL.md.
"""

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "config": (
            "DiscriminatorConfig",
            "GemmaSpec",
            "Human0Config",
            "VisionSpec",
            "get_config",
            "list_configs",
        ),
        "human0": ("Human0", "PrefixCache", "make_attention_mask", "sincos_time_embedding"),
        "pi0_weights": ("LoadReport", "load_pi0_checkpoint"),
        "policy": ("Policy", "PolicyConfig"),
        "tokenizer": ("PromptTokenizer", "PromptTooLongError", "byte_tokenizer", "word_tokenizer"),
    },
)
