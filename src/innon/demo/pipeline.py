"""The end-to-end demo: data -> two trainings (with / without the discriminator) -> probes ->
a predicted chunk retargeted to the robot and rendered. Everything offline, on CPU."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .data import ROBOT, DemoDataConfig, generate


@dataclass(frozen=True)
class DemoConfig:
    data: DemoDataConfig = DemoDataConfig()
    recipe: str = "demo"
    steps: int = 0  # 0: the recipe's
    batch_size: int = 0  # 0: the recipe's
    probe_samples_per_episode: int = 10
    progress: bool = True


@dataclass
class RunSummary:
    name: str
    discriminator: bool
    final_loss: float
    fm_loss: float
    disc_acc: float | None
    probe_accuracy: float
    probe_balanced_accuracy: float
    steps: int
    train_seconds: float
    steps_per_s: float
    checkpoint: str
    probe_pngs: dict[str, str]


def _train(recipe_name: str, data: Path, out: Path, discriminator: bool, cfg: DemoConfig):
    from innon.train import resolve, train

    toks = [
        "--data.path",
        str(data),
        "--out-dir",
        str(out),
        f"model.discriminator={str(discriminator).lower()}",
    ]
    if cfg.steps:
        toks += ["--steps", str(cfg.steps)]
    if cfg.batch_size:
        toks += ["--batch-size", str(cfg.batch_size)]
    if not cfg.progress:
        toks += ["--no-progress"]
    recipe = resolve(recipe_name, toks)
    t0 = time.perf_counter()
    res = train(recipe)
    return recipe, res, time.perf_counter() - t0


def format_table(rows: list[RunSummary]) -> str:
    head = ("model", "final loss", "FM loss", "disc. accuracy", "probe accuracy (held-out episodes)")
    body = [
        (
            r.name,
            f"{r.final_loss:.4f}",
            f"{r.fm_loss:.4f}",
            "—" if r.disc_acc is None else f"{r.disc_acc:.3f}",
            f"{r.probe_accuracy:.3f} (balanced {r.probe_balanced_accuracy:.3f})",
        )
        for r in rows
    ]
    w = [max(len(x[i]) for x in (head, *body)) for i in range(len(head))]
    line = lambda cells: "| " + " | ".join(c.ljust(k) for c, k in zip(cells, w)) + " |"  # noqa: E731
    return "\n".join([line(head), "|" + "|".join("-" * (k + 2) for k in w) + "|", *map(line, body)])


def predict_and_render(checkpoint: Path, data: Path, out: Path, episode_kind: str = ROBOT) -> dict:
    """Sample one action chunk on a robot frame, unnormalise it, retarget it to the robot (IK),
    replay it in MuJoCo and write the frames (mp4 + a PNG strip); compare it with the recorded chunk."""
    import torch

    from innon.analysis.probe import load_for_probe
    from innon.datasets.loader import LoaderConfig, MixtureDataset
    from innon.robots import load_robot
    from innon.sim.interface import MujocoRobot
    from innon.sim.render import write_mp4
    from innon.space import layout

    from ..train.build import ModelCollate

    model, normalizer, ck = load_for_probe(checkpoint)
    model.eval()
    c = model.cfg
    lc = LoaderConfig(
        action_horizon=c.action_horizon,
        image_height=c.vision.image_size,
        image_width=c.vision.image_size,
        train=False,
        normalization=normalizer.mode,
    )
    ds = MixtureDataset.from_paths([data], lc, normalizer=normalizer)
    src = ds.sources[0]
    e = next(i for i, emb in enumerate(src.embodiment) if emb == episode_kind)
    index = int(ds.offsets[0] + src.starts[e])
    sample = ds[index]
    batch = ModelCollate(ds.image_keys, model.tokenizer)([sample])
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(1, c.action_horizon, c.action_dim, generator=g)
    with torch.no_grad():
        pred = model.sample_actions(batch, noise=noise)[0, :, : layout.DIM].numpy()
    mask = np.asarray(sample["action_mask"], bool)
    valid = mask.any(1)
    act = normalizer.unnormalize(pred.astype(np.float64), episode_kind, "action", mask=mask)
    ref = normalizer.unnormalize(np.asarray(sample["action"], np.float64), episode_kind, "action", mask=mask)
    robot = load_robot(ROBOT)
    q = robot.inverse(act[valid], mask[valid])
    wp = [layout.WRIST_POSITION[s] for s in layout.SIDES]
    err = float(np.mean([np.linalg.norm(act[valid][:, sl] - ref[valid][:, sl], axis=-1).mean() for sl in wp]))
    sim = MujocoRobot(robot)
    try:
        frames, _ = sim.play(q)
    finally:
        sim.close()
    out.mkdir(parents=True, exist_ok=True)
    mp4 = write_mp4(out / "predicted_chunk_robot.mp4", frames, fps=30)
    picks = np.linspace(0, len(frames) - 1, min(4, len(frames))).round().astype(int)
    from PIL import Image

    png = out / "predicted_chunk_robot.png"
    tmp = png.with_suffix(".tmp.png")
    Image.fromarray(np.concatenate(list(frames[picks]), axis=1)).save(tmp)
    tmp.replace(png)
    np.savez(
        out / "predicted_chunk.npz",
        actions=act,
        recorded=ref,
        mask=mask,
        q=q,
        joint_names=np.array(robot.joint_names),
    )
    return {
        "checkpoint": str(ck),
        "dataset_index": index,
        "chunk_steps": int(valid.sum()),
        "wrist_position_error_m": err,
        "mp4": str(mp4),
        "png": str(png),
    }


def run_demo(out: Path, cfg: DemoConfig = DemoConfig()) -> dict:
    """The whole demo; writes OUT/data, OUT/runs/{with,without}_discriminator, OUT/probe/*, OUT/chunk/*,
    OUT/summary.json and OUT/summary.md; returns the summary."""
    import torch

    from innon.analysis.probe import ProbeConfig, plot_probabilities, probe_checkpoint

    # one compute thread: on a small shared machine more threads oversubscribe the cores and
    # run many times slower, not faster (measured: 8.5 s/step with 2 threads at load 7 vs 0.3 s)
    torch.set_num_threads(1)
    out = Path(out)
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    data = out / "data"
    if (data / "meta" / "info.json").is_file():
        print(f"[1/4] reusing the dataset in {data} (delete it to regenerate)")
        timings["data_s"] = 0.0
    else:
        print(
            f"[1/4] rendering {cfg.data.human_episodes} human + {cfg.data.robot_episodes} robot episodes in MuJoCo"
        )
        timings["data_s"] = generate(data, cfg.data, progress=cfg.progress)["seconds"]
    rows: list[RunSummary] = []
    probes = {}
    for k, disc in enumerate((True, False)):
        name = "with discriminator" if disc else "without discriminator"
        tag = "with_discriminator" if disc else "without_discriminator"
        print(f"[{2 + k}/4] training the tiny Human0 {name}")
        recipe, res, secs = _train(cfg.recipe, data, out / "runs" / tag, disc, cfg)
        timings[f"train_{tag}_s"] = secs
        t0 = time.perf_counter()
        pr, paths = probe_checkpoint(
            res.checkpoint,
            [data],
            out / "probe" / tag,
            samples_per_episode=cfg.probe_samples_per_episode,
            config=ProbeConfig(),
            name=name,
            progress=cfg.progress,
        )
        timings[f"probe_{tag}_s"] = time.perf_counter() - t0
        probes[name] = pr
        # the last log window is noisy (the adversarial game oscillates): average the final 10 %
        tail = [h for h in res.history if h["step"] > res.step - max(res.step // 10, 1)] or [res.metrics]
        m = {k: float(np.mean([h[k] for h in tail if k in h])) for k in ("loss", "fm_loss", "disc_acc")}
        rows.append(
            RunSummary(
                name=name,
                discriminator=disc,
                final_loss=float(m["loss"]),
                fm_loss=float(m["fm_loss"]),
                disc_acc=float(m["disc_acc"]) if disc else None,
                probe_accuracy=pr.accuracy,
                probe_balanced_accuracy=pr.balanced_accuracy,
                steps=res.step,
                train_seconds=secs,
                steps_per_s=res.steps_per_s,
                checkpoint=str(res.checkpoint),
                probe_pngs={k: str(v) for k, v in paths.items() if k != "json"},
            )
        )
    both = plot_probabilities(probes, out / "probe" / "probe_probabilities_both.png")
    print("[4/4] one predicted chunk, retargeted to the robot and rendered")
    t0 = time.perf_counter()
    chunk = predict_and_render(Path(rows[0].checkpoint), data, out / "chunk")
    timings["chunk_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all
    table = format_table(rows)
    summary = {
        "table": table,
        "runs": [asdict(r) for r in rows],
        "probe_probabilities_both": str(both),
        "chunk": chunk,
        "timings": timings,
        "config": asdict(cfg),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    md = [
        "# innon demo",
        "",
        "Losses and discriminator accuracy: mean over the last 10 % of training steps.",
        "",
        table,
        "",
        *(
            f"- {r.name}: confusion {r.probe_pngs['confusion']}, probabilities {r.probe_pngs['probabilities']}"
            for r in rows
        ),
        f"- both models' probabilities: {both}",
        f"- predicted chunk on {ROBOT}: {chunk['mp4']} ({chunk['png']}), "
        f"wrist position error vs recorded {chunk['wrist_position_error_m'] * 100:.1f} cm",
        f"- wall time {timings['total_s']:.0f} s",
    ]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    return summary
