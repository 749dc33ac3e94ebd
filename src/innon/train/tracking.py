"""Experiment tracking beside TensorBoard: Weights & Biases runs (optional ``wandb`` package).

A run directory is one W&B run: named after the directory (``TrainRecipe.label``), its files in
``RUN/wandb``, the recipe as its config, resumed with the run (the id is kept in
``RUN/wandb_run_id``). The mode is the recipe's ``wandb_mode`` when set, else wandb's own
(``WANDB_MODE=offline``: everything stays in local files, nothing is sent; upload later with
``wandb sync RUN/wandb/offline-run-*``). `log_media` logs figures and tables at the end of a job
(`innon eval run` logs its probe figures and result tables that way).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from innon.atomic import write_text

WANDB_ID_FILE = "wandb_run_id"


def gpu_memory(device) -> dict[str, float]:
    """CUDA memory of ``device`` in GiB: allocated now, the run's peak, reserved by the allocator."""
    import torch

    g = 2**30
    return {
        "gpu/memory_allocated_gb": torch.cuda.memory_allocated(device) / g,
        "gpu/max_memory_allocated_gb": torch.cuda.max_memory_allocated(device) / g,
        "gpu/memory_reserved_gb": torch.cuda.memory_reserved(device) / g,
    }


def _wandb():
    try:
        import wandb
    except ImportError as e:
        raise RuntimeError(
            "--wandb asked for but the wandb package is not installed (pip install 'innon[wandb]')"
        ) from e
    return wandb


def init_wandb(out: Path, *, project: str, name: str, config: Mapping[str, Any], mode: str = "",
               job_type: str = "train", resume: bool = False):  # fmt: skip
    """A W&B run for the directory ``out`` (see the module docstring)."""
    wandb = _wandb()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    id_file = out / WANDB_ID_FILE
    run_id = id_file.read_text().strip() if resume and id_file.is_file() else None
    run = wandb.init(
        project=project,
        name=name,
        config=dict(config),
        dir=str(out),
        mode=mode or None,
        id=run_id,
        resume="allow" if run_id else None,
        job_type=job_type,
    )
    write_text(id_file, run.id)
    return run


def start_wandb(recipe, out: Path):
    """The training run's W&B run (`innon train ... --wandb`)."""
    return init_wandb(
        out, project=recipe.wandb_project, name=recipe.label, config=recipe.to_dict(),
        mode=recipe.wandb_mode, resume=recipe.resume,
    )  # fmt: skip


def finish_wandb(run) -> None:
    """Finish ``run`` and, unless another run is active, stop wandb's local service: its files
    (``run-<id>.wandb`` in offline mode) are complete when this returns, not some time later."""
    wandb = _wandb()
    run.finish()
    if wandb.run is None:
        wandb.teardown()


def log_media(run, images: Mapping[str, str | Path] = (),
              tables: Mapping[str, tuple[Sequence[str], Sequence[Sequence[Any]]]] = ()) -> list[str]:  # fmt: skip
    """Log image files (missing ones are skipped) and tables ``{key: (columns, rows)}`` in one
    step; returns the keys logged."""
    wandb = _wandb()
    payload: dict[str, Any] = {}
    for key, path in dict(images).items():
        if path and Path(path).is_file():
            payload[key] = wandb.Image(str(path))
    for key, (cols, rows) in dict(tables).items():
        payload[key] = wandb.Table(columns=list(cols), data=[list(r) for r in rows])
    if payload:
        run.log(payload)
    return sorted(payload)
