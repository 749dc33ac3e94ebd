"""`innon probe CHECKPOINT --data DIR[,DIR]`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from innon.cli import arg, command


@command("probe")
@dataclass(frozen=True)
class Probe:
    """Linear-probe the embodiment from a checkpoint's intermediate visual + proprioceptive tokens.

    --features: disc_input (default) = exactly the discriminator's inputs (projected SigLIP tokens
    + state latent); disc_visual = their visual part alone (no state latent); tokens = disc_input
    + the final state token; state_token; disc_pooled = the
    discriminator's attention-pooled vector (models with a discriminator only). Trains an MLP (human vs robot) on the episodes of one split of DATA, reports held-out accuracy
    and writes the confusion matrix and per-class probability box plot (PNG) and probe.json to OUT.
    CHECKPOINT: a trainer checkpoint, a run directory (its newest checkpoint) or a save_pretrained dir.
    """

    checkpoint: Path = arg(help="checkpoint or run directory", positional=True)
    data: str = arg(help="unified dataset folder(s), comma-separated, with human and robot episodes")
    out: Path = arg(Path("probe_out"), help="output folder")
    samples_per_episode: int = arg(8, help="evenly spaced frames per episode", min=1)
    features: Literal["disc_input", "disc_visual", "tokens", "state_token", "disc_pooled"] = arg(
        "disc_input", help="which features to probe (see above)"
    )
    pool: Literal["mean", "flatten"] = arg("mean", help="visual tokens: mean over tokens or flattened")
    test_fraction: float = arg(0.3, help="fraction of each class's episodes held out", above=0.0, max=0.9)
    epochs: int = arg(300, help="probe training epochs (full batch)", min=1)
    ema: bool = arg(False, help="probe the EMA weights")
    seed: int = arg(0, help="split and probe seed")

    def run(self) -> int:
        from innon.errors import UserError

        from .probe import ProbeConfig, ProbeError, probe_checkpoint

        try:
            res, paths = probe_checkpoint(
                self.checkpoint,
                [p for p in self.data.split(",") if p],
                self.out,
                samples_per_episode=self.samples_per_episode,
                feature_set=self.features,
                pool=self.pool,
                config=ProbeConfig(epochs=self.epochs, test_fraction=self.test_fraction, seed=self.seed),
                ema=self.ema,
            )
        except ProbeError as e:  # a UserError for innon.cli: one line on stderr, exit code 2
            raise UserError(str(e)) from e
        cm = res.confusion
        print(f"held-out accuracy {res.accuracy:.3f} (balanced {res.balanced_accuracy:.3f}), "
              f"train {res.train_accuracy:.3f}; {res.n_train} train / {res.n_test} test samples, "
              f"{res.feature_dim}-d features: {res.feature_set}")  # fmt: skip
        print(f"confusion (rows true robot/human, cols predicted): {cm[0]} {cm[1]}")
        for k, p in paths.items():
            print(f"{k}: {p}")
        return 0
