"""Linear probing of the embodiment (paper Figs. 5 and 6): can an MLP tell human from robot from the
model's intermediate visual and proprioceptive tokens?

``extract_features`` runs ``model.extract_features`` over dataset frames and concatenates the visual
tokens (mean-pooled over valid tokens, or flattened as in the paper) with the state latent and the
state token; ``fit_probe`` trains a small MLP on the episodes of one split and reports held-out
accuracy, the confusion matrix and each sample's predicted probabilities; ``plot_confusion`` and
``plot_probabilities`` draw the paper's two figures. Splits are by EPISODE, so that neighbouring
(near-identical) frames of one episode never sit on both sides.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn

CLASSES = ("robot", "human")  # label 0, 1 (the discriminator's convention: human = 1)


class ProbeError(ValueError):
    """Bad probe input (no episodes of one class, too few samples, shapes)."""


@dataclass(frozen=True)
class ProbeConfig:
    hidden: int = 256
    epochs: int = 300
    lr: float = 1e-3
    weight_decay: float = 1e-4
    test_fraction: float = 0.3
    seed: int = 0


@dataclass
class ProbeResult:
    accuracy: float
    balanced_accuracy: float
    confusion: list[list[int]]  # rows: true robot, human; columns: predicted robot, human
    n_train: int
    n_test: int
    train_accuracy: float
    feature_dim: int
    p_human: list[float] = field(default_factory=list)  # held-out predicted P(human)
    labels: list[int] = field(default_factory=list)  # held-out labels

    def to_dict(self) -> dict:
        return asdict(self)


def split_by_episode(
    groups: np.ndarray, labels: np.ndarray, test_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Boolean (train, test) masks; each class's episodes are split separately (both sides get both)."""
    rng = np.random.default_rng([seed, 0x9B0BE])
    test = np.zeros(len(groups), bool)
    for c in (0, 1):
        eps = np.unique(groups[labels == c])
        if len(eps) < 2:
            raise ProbeError(f"the probe needs >= 2 {CLASSES[c]} episodes to hold one out (have {len(eps)})")
        k = min(len(eps) - 1, max(1, int(round(test_fraction * len(eps)))))
        held = rng.choice(eps, size=k, replace=False)
        test |= np.isin(groups, held) & (labels == c)
    return ~test, test


def fit_probe(
    features: np.ndarray,
    labels: np.ndarray,
    groups: np.ndarray | None = None,
    config: ProbeConfig = ProbeConfig(),
) -> ProbeResult:
    """Train the MLP on the train split (standardised features, class-balanced loss); evaluate held out.

    ``groups``: episode id per sample for the split (default: each sample its own group).
    """
    X = np.asarray(features, np.float32)
    y = np.asarray(labels, np.int64)
    if X.ndim != 2 or len(X) != len(y):
        raise ProbeError(f"features {X.shape} and labels {y.shape} do not match")
    g = np.arange(len(y)) if groups is None else np.asarray(groups)
    tr, te = split_by_episode(g, y, config.test_fraction, config.seed)
    mu, sd = X[tr].mean(0), X[tr].std(0) + 1e-6
    Xs = torch.from_numpy((X - mu) / sd)
    yt = torch.from_numpy(y).float()
    torch.manual_seed(config.seed)
    mlp = nn.Sequential(nn.Linear(X.shape[1], config.hidden), nn.ReLU(), nn.Linear(config.hidden, 1))
    opt = torch.optim.AdamW(mlp.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    n_pos = float(yt[tr].sum())
    pos_weight = torch.tensor((len(yt[tr]) - n_pos) / max(n_pos, 1.0))
    lossf = nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    xtr, ytr = Xs[tr], yt[tr]
    for _ in range(config.epochs):  # full batch: probes are small
        opt.zero_grad()
        lossf(mlp(xtr).squeeze(-1), ytr).backward()
        opt.step()
    with torch.no_grad():
        p = torch.sigmoid(mlp(Xs).squeeze(-1)).numpy()
    pred = (p >= 0.5).astype(np.int64)
    cm = np.zeros((2, 2), np.int64)
    np.add.at(cm, (y[te], pred[te]), 1)
    recalls = [cm[c, c] / max(cm[c].sum(), 1) for c in (0, 1)]
    return ProbeResult(
        accuracy=float((pred[te] == y[te]).mean()),
        balanced_accuracy=float(np.mean(recalls)),
        confusion=cm.tolist(),
        n_train=int(tr.sum()),
        n_test=int(te.sum()),
        train_accuracy=float((pred[tr] == y[tr]).mean()),
        feature_dim=int(X.shape[1]),
        p_human=p[te].tolist(),
        labels=y[te].tolist(),
    )


def _pool_visual(visual: torch.Tensor, mask: torch.Tensor, pool: str) -> torch.Tensor:
    if pool == "flatten":
        return (visual * mask[..., None]).flatten(1)
    m = mask[..., None].to(visual.dtype)
    return (visual * m).sum(1) / m.sum(1).clamp_min(1.0)


@torch.no_grad()
def extract_features(
    model: nn.Module,
    dataset,
    indices: Sequence[int],
    collate,
    batch_size: int = 32,
    pool: Literal["mean", "flatten"] = "mean",
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> (features (N, F), labels (N,) human = 1, episode groups (N,)) for ``dataset[indices]``."""
    model.eval()
    feats, labels, groups = [], [], []
    it = range(0, len(indices), batch_size)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="probe features", unit="batch")
    dev = next(model.parameters()).device
    for i in it:
        samples = [dataset[int(j)] for j in indices[i : i + batch_size]]
        b = collate(samples)
        b = {k: (v.to(dev) if isinstance(v, torch.Tensor) else v) for k, v in b.items()}
        f = model.extract_features(b)
        parts = [_pool_visual(f["visual"].float(), f["visual_mask"].bool(), pool)]
        parts += [f[k].float() for k in ("state_latent", "state_token") if k in f]
        feats.append(torch.cat(parts, -1).cpu().numpy())
        labels += [int(bool(s["is_human"])) for s in samples]
        groups += [f"{s.get('source', '')}/{s.get('episode_index', j)}" for s, j in zip(samples, indices[i:])]
    _, gid = np.unique(np.asarray(groups), return_inverse=True)
    return np.concatenate(feats), np.asarray(labels), gid


def plot_confusion(result: ProbeResult, png: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cm = np.asarray(result.confusion, float)
    rate = cm / np.maximum(cm.sum(1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(4.2, 3.8))
    im = ax.imshow(rate, vmin=0, vmax=1, cmap="Blues")
    for r in range(2):
        for c in range(2):
            ax.text(c, r, f"{rate[r, c]:.0%}\n({int(cm[r, c])})", ha="center", va="center",
                    color="white" if rate[r, c] > 0.5 else "black")  # fmt: skip
    ax.set_xticks([0, 1], CLASSES)
    ax.set_yticks([0, 1], CLASSES)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title or f"linear probe: held-out accuracy {result.accuracy:.0%}", fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def plot_probabilities(results: dict[str, ProbeResult], png: Path) -> Path:
    """Box plot of the predicted probability of each sample's own embodiment, per class (Fig. 6);
    one group of boxes per model (e.g. with / without the discriminator)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2.0 + 3.2 * len(results), 3.8))
    data, ticks, pos = [], [], []
    for k, (name, r) in enumerate(results.items()):
        p, y = np.asarray(r.p_human), np.asarray(r.labels)
        for c in (0, 1):
            own = p[y == c] if c == 1 else 1 - p[y == c]
            data.append(own)
            pos.append(3 * k + c)
            ticks.append(f"{name}\n{CLASSES[c]}")
    ax.boxplot(data, positions=pos, widths=0.7)
    ax.axhline(0.5, color="gray", ls="--", lw=0.8)
    ax.set_xticks(pos, ticks, fontsize=7)
    ax.set_ylim(-0.02, 1.02)
    ax.set_ylabel("predicted probability of its embodiment")
    ax.set_title("linear probe on intermediate features (held out)", fontsize=9)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def load_for_probe(checkpoint: Path, ema: bool = False):
    """A Human0 and its normaliser from a trainer checkpoint, a run directory, or save_pretrained's."""
    from innon.model import Human0

    from ..train.checkpoint import latest_checkpoint, load_weights

    d = Path(checkpoint)
    if (d / "checkpoints").is_dir():
        latest = latest_checkpoint(d / "checkpoints")
        if latest is None:
            raise ProbeError(f"{d}: run directory without a complete checkpoint")
        d = latest
    if not (d / "config.json").is_file():
        raise ProbeError(f"{d}: no config.json (not a Human0 checkpoint)")
    model = Human0.from_pretrained(d)
    if ema:
        if not (d / "ema.safetensors").is_file():
            raise ProbeError(f"{d}: --ema asked for but the checkpoint has no ema.safetensors")
        model.load_state_dict(load_weights(d / "ema.safetensors"), strict=False)
    normalizer = None
    if (d / "normalizer.json").is_file():
        from innon.datasets.normalize import Normalizer

        normalizer = Normalizer.load(d / "normalizer.json")
    return model, normalizer, d


def probe_checkpoint(
    checkpoint: Path,
    data: Sequence[str | Path],
    out: Path,
    *,
    samples_per_episode: int = 8,
    pool: Literal["mean", "flatten"] = "mean",
    config: ProbeConfig = ProbeConfig(),
    ema: bool = False,
    name: str = "",
    progress: bool = True,
) -> tuple[ProbeResult, dict[str, Path]]:
    """Extract features of ``checkpoint`` on the datasets ``data``, fit the probe, write the PNGs + JSON."""
    from innon.datasets.loader import LoaderConfig, MixtureDataset

    from ..train.build import ModelCollate

    model, normalizer, d = load_for_probe(checkpoint, ema)
    cfg = model.cfg
    lc = LoaderConfig(
        action_horizon=cfg.action_horizon,
        image_height=cfg.vision.image_size,
        image_width=cfg.vision.image_size,
        train=False,
        normalization="quantile" if normalizer is None else normalizer.mode,
    )
    ds = MixtureDataset.from_paths([str(p) for p in data], lc, normalizer=normalizer)
    # evenly spaced frames of every episode
    idx = []
    for s, src in enumerate(ds.sources):
        for start, n in zip(src.starts, src.lengths):
            k = min(samples_per_episode, int(n))
            idx += (ds.offsets[s] + start + np.linspace(0, n - 1, k).round().astype(int)).tolist()
    collate = ModelCollate(ds.image_keys, model.tokenizer)
    X, y, g = extract_features(model, ds, idx, collate, pool=pool, progress=progress)
    res = fit_probe(X, y, g, config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    label = name or d.parent.parent.name or d.name
    paths = {
        "confusion": plot_confusion(
            res, out / "probe_confusion.png", f"{label}: held-out accuracy {res.accuracy:.0%}"
        ),
        "probabilities": plot_probabilities({label: res}, out / "probe_probabilities.png"),
    }
    js = out / "probe.json"
    tmp = js.with_suffix(".json.tmp")
    tmp.write_text(
        json.dumps({"checkpoint": str(d), "data": [str(p) for p in data], **res.to_dict()}, indent=1)
    )
    tmp.replace(js)
    paths["json"] = js
    return res, paths
