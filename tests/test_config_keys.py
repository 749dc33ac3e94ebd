"""Config loaders refuse unknown keys with a suggestion and name missing or out-of-range fields
(issue 11, items 13 and 14): a typo must never silently become a default."""

from __future__ import annotations

import pytest

from innon.errors import UserError, check_keys, suggest


def test_suggest_and_check_keys():
    assert suggest("wieght", ["weight", "path"]) == " (did you mean 'weight'?)"
    assert suggest("zzz", ["weight", "path"]) == ""
    check_keys({"path": 1}, ["path", "weight"], "x.yaml")
    with pytest.raises(
        UserError, match=r"^x\.yaml: unknown key 'pth' \(did you mean 'path'\?\); known: path, weight$"
    ):
        check_keys({"pth": 1}, ["path", "weight"], "x.yaml")


def test_model_config_from_dict_refuses_typos_and_names_missing_fields():
    from innon.model import Human0Config, get_config

    d = get_config("tiny").to_dict()
    assert Human0Config.from_dict(d) == get_config("tiny")
    typo = {**d, "action_horizn": 4}
    with pytest.raises(ValueError, match=r"unknown key 'action_horizn' \(did you mean 'action_horizon'"):
        Human0Config.from_dict(typo)
    nested = {**d, "vision": {**d["vision"], "image_szie": 32}}
    with pytest.raises(
        ValueError, match=r"config\.vision: unknown key 'image_szie' \(did you mean 'image_size'\?\)"
    ):
        Human0Config.from_dict(nested)
    with pytest.raises(ValueError, match="missing field 'backbone'"):
        Human0Config.from_dict({k: v for k, v in d.items() if k != "backbone"})


def test_train_recipe_from_dict_and_overrides_refuse_typos():
    from innon.train.recipes import RecipeError, TrainRecipe, get_recipe, resolve

    r = get_recipe("demo")
    assert TrainRecipe.from_dict(r.to_dict()) == r
    d = r.to_dict()
    d["optim"] = {**d["optim"], "lrr": 1.0}
    with pytest.raises(RecipeError, match=r"recipe: optim: unknown key 'lrr' \(did you mean 'lr'\?\)"):
        TrainRecipe.from_dict(d)
    with pytest.raises(RecipeError, match=r"unknown key 'batch_sise' \(did you mean 'batch_size'"):
        TrainRecipe.from_dict({**r.to_dict(), "batch_sise": 4})
    # a typo in an override key gets a spelling suggestion too (not only same-leaf matches)
    with pytest.raises(RecipeError, match=r"'optim\.lrr' \(did you mean 'optim\.lr'"):
        resolve("demo", ["--optim.lrr", "1e-4"])


@pytest.mark.parametrize(
    ("tokens", "message"),
    [
        (["--batch-size", "0"], "batch_size = 0: must be >= 1"),
        (["--grad-accum", "0"], "grad_accum = 0: must be >= 1"),
        (["--optim.lr", "nan"], "optim.lr='nan': expected a finite number"),
        (["--optim.lr", "inf"], "optim.lr='inf': expected a finite number"),
        (["--optim.lr", "0"], "optim.lr = 0.0: must be > 0"),
        (["--optim.beta2", "1"], "optim.beta2 = 1.0: must be < 1"),
        (["--save-every", "0"], "save_every = 0: must be >= 1"),
    ],
)
def test_train_recipe_values_are_checked(tokens, message):
    from innon.train.recipes import RecipeError, resolve

    with pytest.raises(RecipeError) as e:
        resolve("demo", tokens).check()
    assert message in str(e.value)
