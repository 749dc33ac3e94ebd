"""The adversarial part of a real training run: metrics only with a discriminator, its own learning
rate and extra steps, no discriminator without human data, the training tasks' vocabulary saved."""

from __future__ import annotations

import json
import math

import pytest
import torch

from innon.train import resolve, train
from innon.train.checkpoint import latest_checkpoint, load_weights


def _recipe(data, out, *extra: str):
    return resolve(
        "demo",
        [
            "--steps", "2", "--batch-size", "4", "--data.path", str(data), "--out-dir", str(out),
            "--log-every", "1", "--no-tensorboard", "--no-progress", "optim.ema_decay=0", *extra,
        ],
    )  # fmt: skip


def _metrics(out) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_disc_metrics_only_with_a_discriminator_and_the_run_name_in_the_progress_bar(
    mixed_dataset, tmp_path, capsys
):
    with_d = tmp_path / "human0-mini"
    train(_recipe(mixed_dataset, with_d, "--progress"))
    err = capsys.readouterr().err
    assert "train human0-mini" in err  # the run's name (its out_dir), not just the recipe's
    assert "disc_bal_acc" in err and "L_D/chance" in err
    m = _metrics(with_d)[-1]
    assert 0.0 <= m["disc_bal_acc"] <= 1.0
    # two classes in the batch: chance is 2 ln 2, and the ratio is reported against it
    assert m["disc_chance"] == pytest.approx(2 * math.log(2))
    assert m["disc_loss_vs_chance"] == pytest.approx(m["disc_loss"] / m["disc_chance"])
    # the GRL coefficient follows Ganin's schedule over the run's 2 steps: p = 0, then 1/2
    coefs = [r["grl_coef"] for r in _metrics(with_d)]
    assert coefs == pytest.approx([0.0, 2 / (1 + math.exp(-5)) - 1])

    without = tmp_path / "no-disc"
    train(
        _recipe(
            mixed_dataset, without, "model.discriminator.enabled=false", "--run-name", "vanilla", "--progress"
        )
    )
    err = capsys.readouterr().err
    assert "train vanilla" in err and "disc" not in err
    assert not any(k.startswith("disc") or k == "grl_coef" for r in _metrics(without) for k in r)


def test_no_discriminator_without_human_data(mixed_dataset, tmp_path, capsys):
    out = tmp_path / "robot-only"
    res = train(_recipe(mixed_dataset, out, "data.human_fraction=0"))
    assert "hold no human episodes: model.discriminator.enabled switched off" in capsys.readouterr().out
    ck = latest_checkpoint(out / "checkpoints")
    cfg = json.loads((ck / "config.json").read_text())["config"]
    assert cfg["discriminator"]["enabled"] is False
    assert json.loads((ck / "recipe.json").read_text())["model"]["discriminator"]["enabled"] is False
    assert not any(k.startswith("disc_") for k in res.metrics)
    assert not any(k.startswith("discriminator.") for k in load_weights(ck / "model.safetensors"))


def test_discriminator_lr_and_extra_steps_move_only_the_discriminator(mixed_dataset, tmp_path):
    one = tmp_path / "k1"
    three = tmp_path / "k3"
    train(_recipe(mixed_dataset, one, "--steps", "1", "model.discriminator.lr=0.004"))
    train(
        _recipe(
            mixed_dataset,
            three,
            "--steps",
            "1",
            "model.discriminator.lr=0.004",
            "model.discriminator.updates=3",
        )
    )
    ck1, ck3 = latest_checkpoint(one / "checkpoints"), latest_checkpoint(three / "checkpoints")
    w1, w3 = load_weights(ck1 / "model.safetensors"), load_weights(ck3 / "model.safetensors")
    disc = [k for k in w1 if k.startswith("discriminator.")]
    rest = [k for k in w1 if not k.startswith("discriminator.")]
    assert disc and rest
    # the extra updates see detached features: every other weight is bit-identical
    assert all(torch.equal(w1[k], w3[k]) for k in rest)
    assert any(not torch.equal(w1[k], w3[k]) for k in disc)
    assert "disc_extra_loss" in _metrics(three)[-1] and "disc_extra_loss" not in _metrics(one)[-1]
    # the discriminator's parameter groups run at disc_lr / lr times the schedule's lr
    groups = torch.load(ck1 / "optimizer.pt", weights_only=False)["param_groups"]
    recipe = _recipe(mixed_dataset, one)
    scales = sorted({g["lr_scale"] for g in groups})
    assert scales == pytest.approx([1.0, 0.004 / recipe.optim.lr])
    for g in groups:
        assert g["lr"] == pytest.approx(groups[0]["lr"] / groups[0]["lr_scale"] * g["lr_scale"])


def test_the_training_tasks_words_are_the_saved_vocabulary(mixed_dataset, tmp_path):
    from innon.model import Human0

    out = tmp_path / "vocab"
    train(_recipe(mixed_dataset, out, "--steps", "1"))
    model = Human0.from_pretrained(latest_checkpoint(out / "checkpoints"))
    tok = model.tokenizer
    assert tok.is_word_level
    assert tok.unknown_words(["pick up the cube", "wave hello"]) == []  # the dataset's two tasks
    assert tok.unknown_words(["pick up the purple cylinder"]) == ["cylinder", "purple"]
    ids, mask = model.tokenize(["wave hello"])
    assert [tok.tokenizer.id_to_token(int(i)) for i in ids[0][mask[0]]] == ["<bos>", "wave", "hello"]
