"""Analysis of trained models: the linear probe of the embodiment (paper Figs. 5, 6). See docs/TRAINING.md.

Exports are lazy: command discovery (`innon --help`) imports this package and must not pull in torch.
"""

from __future__ import annotations

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "probe": (
            "CLASSES",
            "FEATURE_SETS",
            "Features",
            "ProbeConfig",
            "ProbeError",
            "ProbeResult",
            "episode_frames",
            "extract_features",
            "feature_vector",
            "features_of",
            "fit_probe",
            "load_for_probe",
            "plot_confusion",
            "plot_probabilities",
            "probe_checkpoint",
            "split_by_episode",
        ),
    },
)
