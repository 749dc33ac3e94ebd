"""Evaluation in simulation: tasks with success criteria, their demonstration data, closed-loop
trials through the deployment runtime, the four variants, and the paper's result tables
(``innon eval run``). See docs/EVALUATION.md.

Exports are lazy: command discovery imports this package and must not pull in torch or mujoco.
"""

from __future__ import annotations

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "closed_loop": ("ClosedLoopConfig", "run_episode", "run_trial"),
        "presets": ("EvalPreset", "PresetError", "get_preset", "list_presets", "with_overrides"),
        "results": ("ResultsError", "TrialRecord", "check_results", "wilson_interval", "write_results"),
        "variants": (
            "VARIANTS",
            "VARIANT_NAMES",
            "Variant",
            "get_variant",
            "train_variant",
            "variant_recipe",
        ),
    },
)
