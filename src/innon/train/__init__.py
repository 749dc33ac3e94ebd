"""Training: recipes as data, a resumable DDP/FSDP2 loop, atomic checkpoints. See docs/TRAINING.md.

    from innon.train import get_recipe, resolve, train
    result = train(resolve("demo", ["--steps", "50"]))

Import-light: the loop (torch) loads on first use of :func:`train`.
"""

from .recipes import (
    DataSpec,
    ModelSpec,
    OptimSpec,
    RecipeError,
    TrainRecipe,
    apply_overrides,
    get_recipe,
    list_recipes,
    parse_overrides,
    resolve,
)


def train(recipe, **kw):
    """Run a training recipe (see :func:`innon.train.loop.train`)."""
    from .loop import train as _train

    return _train(recipe, **kw)


__all__ = [
    "DataSpec",
    "ModelSpec",
    "OptimSpec",
    "RecipeError",
    "TrainRecipe",
    "apply_overrides",
    "get_recipe",
    "list_recipes",
    "parse_overrides",
    "resolve",
    "train",
]
