"""Training: recipes as data, a resumable DDP/FSDP2 loop, atomic checkpoints. See docs/TRAINING.md.

    from innon.train import get_recipe, resolve, train
    result = train(resolve("demo", ["--steps", "50"]))

Exports are lazy (`innon._lazy.lazy_exports`): the loop (torch) loads on first use of `train`.
"""

from __future__ import annotations

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "loop": ("train",),
        "recipes": (
            "DataSpec",
            "FinetuneSpec",
            "OptimSpec",
            "RecipeError",
            "TrainRecipe",
            "Weights",
            "apply_overrides",
            "get_recipe",
            "list_recipes",
            "parse_overrides",
            "resolve",
        ),
    },
)
