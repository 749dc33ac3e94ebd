"""`innon train RECIPE [overrides]` and `innon train --list`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from innon.cli import arg, command


@command("train")
@dataclass(frozen=True)
class Train:
    """Train a named recipe (see --list), single process or under torchrun (DDP / FSDP2).

    Overrides follow the recipe, as `--steps 100 --batch-size 4 --data.path DIR` or
    `optim.lr=1e-4 model.discriminator=false`; `--resume` continues from the newest checkpoint of
    the run directory (`--out-dir`, default runs/RECIPE). `--list --keys` shows every key.
    Multi-GPU: `torchrun --nproc-per-node 8 -m innon.cli train pretrain`.
    """

    recipe: str = arg("", help="recipe name", positional=True)
    overrides: tuple[str, ...] = dataclasses.field(
        default=(), metadata={"help": "recipe overrides", "positional": True, "remainder": True}
    )
    list: bool = arg(False, help="list the recipes and exit")
    keys: bool = arg(False, help="with --list: every override key and its type")
    dry_run: bool = arg(False, help="print the resolved recipe as JSON and exit")

    def run(self) -> int:
        from .recipes import RecipeError, format_recipes, override_keys, resolve

        # flags written after the recipe land among the overrides (argparse REMAINDER)
        own = {"--list", "--keys", "--dry-run"}
        toks = [t for t in self.overrides if t not in own]
        flags = {t for t in self.overrides if t in own}
        listing, keys, dry = (
            self.list or "--list" in flags,
            self.keys or "--keys" in flags,
            self.dry_run or "--dry-run" in flags,
        )
        if listing or not self.recipe:
            print(format_recipes())
            if keys:
                print("\noverride keys:")
                for k, tp in override_keys().items():
                    print(f"  {k:32s} {getattr(tp, '__name__', str(tp))}")
            return 0 if listing else 2
        try:
            recipe = resolve(self.recipe, toks)
        except RecipeError as e:
            print(f"innon train: {e}")
            return 2
        if dry:
            print(recipe.to_json())
            return 0
        from .dist import init_distributed, shutdown
        from .loop import train

        info = init_distributed()
        try:
            res = train(recipe, info=info)
        except RecipeError as e:  # e.g. missing pi0 weights or data: a message, not a traceback
            print(f"innon train {recipe.name}: {e}")
            return 2
        except (FileNotFoundError, ValueError) as e:
            if type(e).__name__ not in ("LoaderError", "MixtureError", "DatasetError", "FileNotFoundError"):
                raise
            print(f"innon train {recipe.name}: {e}")
            return 2
        finally:
            shutdown(info)
        if info.is_main:
            m = res.metrics
            disc = f"disc_bal_acc {m['disc_bal_acc']:.3f}, " if "disc_bal_acc" in m else ""
            print(
                f"done {recipe.label}: step {res.step}, loss {m.get('loss', float('nan')):.4f}, "
                f"{disc}{res.steps_per_s:.2f} steps/s; checkpoint {res.checkpoint}"
            )
        return 0
