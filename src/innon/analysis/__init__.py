"""Analysis of trained models: the linear probe of the embodiment (paper Figs. 5, 6). See docs/TRAINING.md."""

from .probe import (
    CLASSES,
    ProbeConfig,
    ProbeError,
    ProbeResult,
    extract_features,
    fit_probe,
    plot_confusion,
    plot_probabilities,
    probe_checkpoint,
    split_by_episode,
)

__all__ = [
    "CLASSES",
    "ProbeConfig",
    "ProbeError",
    "ProbeResult",
    "extract_features",
    "fit_probe",
    "plot_confusion",
    "plot_probabilities",
    "probe_checkpoint",
    "split_by_episode",
]
