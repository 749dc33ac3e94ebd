"""Recipes as data: registry, generated overrides, and the mixtures they really sample."""

from __future__ import annotations

import numpy as np
import pytest

from innon.train import RecipeError, get_recipe, list_recipes, parse_overrides, resolve
from innon.train.build import mixture_for

from .synth import write_mixed


def test_registry_holds_the_paper_recipes():
    names = list_recipes()
    for n in (
        "pretrain",
        "posttrain",
        "posttrain-no-human",
        "posttrain-no-discriminator",
        "posttrain-pi0",
        "demo",
    ):
        assert n in names
    pre, post = get_recipe("pretrain"), get_recipe("posttrain")
    assert (pre.steps, pre.batch_size, pre.model.init.startswith("pi0:")) == (100_000, 160, True)
    assert (post.steps, post.batch_size, post.data.human_fraction) == (30_000, 10, 0.7)
    assert not get_recipe("posttrain-no-discriminator").model.discriminator
    assert get_recipe("posttrain-no-human").data.human_fraction == 0.0
    assert get_recipe("posttrain-pi0").model.config == "pi0"


def test_ablations_run_in_both_stages_as_the_paper_does():
    # w/o human: no human data in either stage, hence no discriminator
    pre, post = get_recipe("pretrain-no-human"), get_recipe("posttrain-no-human")
    assert pre.data.human_fraction == post.data.human_fraction == 0.0
    assert not pre.model.discriminator and not post.model.discriminator
    assert post.model.init == "runs/pretrain-no-human"
    # the vanilla model of the probe figure: no discriminator in either stage
    pre, post = get_recipe("pretrain-no-discriminator"), get_recipe("posttrain-no-discriminator")
    assert not pre.model.discriminator and not post.model.discriminator
    assert post.model.init == "runs/pretrain-no-discriminator"
    assert pre.data == get_recipe("pretrain").data  # the same data as the full model
    # the quick evaluation's recipes: mini, 70 % human, augmentation, loading in the main process
    q = get_recipe("eval-quick")
    assert (q.model.config, q.data.human_fraction, q.data.augment, q.data.num_workers) == (
        "mini",
        0.7,
        True,
        0,
    )
    assert q.model.discriminator and q.model.grl_schedule == "ganin"
    assert not get_recipe("eval-quick-no-disc").model.discriminator
    nh = get_recipe("eval-quick-no-human")
    assert nh.data.human_fraction == 0.0 and not nh.model.discriminator
    p = get_recipe("eval-quick-pi0")
    assert (p.model.config, p.model.vector_dim, p.data.human_fraction) == ("pi0-mini", 59, 0.0)
    r = resolve("eval-quick", ["--data.path", "X", "--steps", "10", "model.disc_steps=2"])
    assert (r.data.path, r.steps, r.model.disc_steps) == ("X", 10, 2)
    assert (post.optim.beta1, post.optim.beta2, post.optim.clip_norm) == (0.9, 0.95, 1.0)


def test_overrides_flags_and_key_value():
    r = resolve(
        "demo",
        [
            "--steps",
            "100",
            "--batch-size",
            "4",
            "--data.path",
            "X",
            "optim.lr=1e-4",
            "--no-tensorboard",
            "--resume",
        ],
    )
    assert (r.steps, r.batch_size, r.data.path, r.optim.lr, r.tensorboard, r.resume) == (
        100,
        4,
        "X",
        1e-4,
        False,
        True,
    )
    assert get_recipe("demo").steps != 100  # the registry entry itself is untouched
    assert parse_overrides(["--model.discriminator=false"]) == {"model.discriminator": "false"}
    assert not resolve("demo", ["model.discriminator=false"]).model.discriminator


@pytest.mark.parametrize(
    "tokens, match",
    [
        (["--stepz", "3"], "unknown override key 'stepz'"),
        (["--steps", "many"], "expected int"),
        (["--parallel", "zero"], "expected one of"),
        (["oops"], "cannot read override"),
    ],
)
def test_bad_overrides_are_clear(tokens, match):
    with pytest.raises(RecipeError, match=match):
        resolve("demo", tokens)


def test_batch_must_divide_over_ranks_and_accumulation():
    with pytest.raises(RecipeError, match="not divisible"):
        resolve("demo", ["--batch-size", "6", "--grad-accum", "4"]).check(world_size=1)


def test_posttrain_samples_70_percent_human(tmp_path):
    # the registered on-task mixture, at a data root holding its two datasets
    write_mixed(tmp_path / "ontask_human", n_human=2, n_robot=0, frames=10)
    write_mixed(tmp_path / "ontask_robot", n_human=0, n_robot=4, frames=10)
    recipe = resolve("posttrain", ["--data.root", str(tmp_path)])
    from innon.datasets.loader import LoaderConfig, MixtureDataset

    ds = MixtureDataset(mixture_for(recipe.data), LoaderConfig(action_horizon=4, normalization="none"))
    from innon.train.build import SamplerStream

    idx = np.array(SamplerStream(ds.sampler(seed=recipe.seed)).take(1000))
    human = np.array([ds.sources[s].embodiment[0] == "human" for s in ds.sampler().source_of(idx)])
    assert abs(human.mean() - 0.7) < 0.01  # robot data are 2x the human frames, yet 70 % human
    # the ablation drops human data entirely
    no_h = resolve("posttrain-no-human", ["--data.root", str(tmp_path)])
    assert all("robot" in s.name for s in mixture_for(no_h.data).sources)
