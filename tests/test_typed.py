"""innon.typed: one typed builder for frozen dataclasses and one dotted-override parser, to any depth."""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from innon import typed
from innon.errors import UserError


class Color(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    lr: float = 0.1
    steps: int = 1
    on: bool = True


@dataclass(frozen=True)
class Middle:
    discriminator: Inner = field(default_factory=Inner)
    mode: Literal["a", "b"] = "a"


@dataclass(frozen=True)
class Outer:
    name: str
    model: Middle = field(default_factory=Middle)
    sizes: tuple[int, ...] = ()
    pair: tuple[float, float] = (0.0, 1.0)
    table: dict[str, Inner] = field(default_factory=dict)
    extra: Inner | None = None
    color: Color = Color.RED
    where: Path = Path(".")


def test_build_round_trips_nested_typed_values():
    o = Outer(
        name="x",
        model=Middle(Inner(0.5, 3, False), "b"),
        sizes=(1, 2),
        pair=(2.0, 3.0),
        table={"k": Inner(steps=4)},
        extra=Inner(),
        color=Color.BLUE,
        where=Path("d"),
    )
    d = dataclasses.asdict(o)
    d["color"], d["where"] = "blue", "d"  # as JSON holds them
    d["sizes"] = [1, 2]  # JSON gives lists
    assert typed.build(Outer, d) == o
    assert typed.build(Outer, {"name": "y", "pair": [1, 2]}).pair == (1.0, 2.0)  # ints are floats
    assert typed.build(Outer, {"name": "y", "extra": None}).extra is None


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, r"^cfg: missing field 'name'$"),
        ({"name": "x", "modle": {}}, r"^cfg: unknown key 'modle' \(did you mean 'model'\?\)"),
        (
            {"name": "x", "model": {"discriminator": {"lrr": 1}}},
            r"^cfg\.model\.discriminator: unknown key 'lrr' \(did you mean 'lr'\?\)",
        ),
        ({"name": "x", "model": 3}, r"^cfg\.model: expected a mapping, got 3$"),
        ({"name": 3}, r"^cfg\.name=3: expected str$"),
        (
            {"name": "x", "model": {"discriminator": {"steps": True}}},
            r"discriminator\.steps=True: expected int",
        ),
        ({"name": "x", "model": {"discriminator": {"steps": 1.5}}}, r"steps=1\.5: expected int"),
        ({"name": "x", "model": {"discriminator": {"lr": "0.1"}}}, r"lr='0\.1': expected float"),
        ({"name": "x", "model": {"discriminator": {"lr": float("nan")}}}, r"expected a finite number"),
        ({"name": "x", "model": {"discriminator": {"on": 1}}}, r"on=1: expected a boolean"),
        ({"name": "x", "model": {"mode": "c"}}, r"cfg\.model\.mode='c': expected one of \('a', 'b'\)"),
        ({"name": "x", "sizes": [1, "2"]}, r"cfg\.sizes\[1\]='2': expected int"),
        ({"name": "x", "sizes": 3}, r"cfg\.sizes=3: expected a list"),
        ({"name": "x", "pair": [1.0]}, r"cfg\.pair=\[1\.0\]: expected 2 values"),
        ({"name": "x", "table": {"k": {"stpes": 1}}}, r"cfg\.table\.k: unknown key 'stpes'"),
        ({"name": "x", "color": "green"}, r"cfg\.color='green': expected one of \('red', 'blue'\)"),
    ],
)
def test_build_refuses_bad_data_naming_the_path(data, message):
    with pytest.raises(UserError, match=message):
        typed.build(Outer, data, "cfg")


def test_build_takes_the_error_class_and_the_path_separator():
    with pytest.raises(KeyError, match=r"recipe: model: unknown key 'x'"):
        typed.build(Outer, {"name": "n", "model": {"x": 1}}, "recipe", error=KeyError, sep=": ")


@pytest.mark.parametrize(
    ("data", "path", "problem"),
    [
        ({}, "cfg.name", "missing"),
        ({"name": "x", "modle": {}}, "cfg", "unknown key 'modle' (did you mean 'model'?)"),
        ({"name": "x", "sizes": [1, "2"]}, "cfg.sizes[1]", "expected int, got '2'"),
        ({"name": "x", "table": {"k": 3}}, "cfg.table.k", "expected a mapping, got 3"),
    ],
)
def test_build_errors_carry_the_field_path_and_the_problem(data, path, problem):
    with pytest.raises(UserError) as e:
        typed.build(Outer, data, "cfg")
    assert e.value.path == path and e.value.problem.startswith(problem), (e.value.path, e.value.problem)


@pytest.mark.parametrize(
    ("key", "text", "value"),
    [
        ("model.discriminator.lr", "1e-4", 1e-4),
        ("model.discriminator.steps", "7", 7),
        ("model.discriminator.on", "off", False),
        ("model.discriminator.on", "Yes", True),
        ("model.mode", "b", "b"),
        ("sizes", "1, 2,3", (1, 2, 3)),
        ("sizes", "", ()),
        ("pair", "0.5,2", (0.5, 2.0)),
        ("color", "blue", Color.BLUE),
        ("where", "a/b", Path("a/b")),
        ("model.discriminator.steps", 8, 8),  # typed values are checked, not parsed
        ("model.discriminator.lr", 1, 1.0),
    ],
)
def test_override_parses_text_at_any_depth(key, text, value):
    assert typed.override(Outer, key, text) == value


@pytest.mark.parametrize(
    ("key", "text", "message"),
    [
        (
            "model.discriminator.lrr",
            "1",
            r"unknown override key 'model\.discriminator\.lrr' \(did you mean 'model\.discriminator\.lr'",
        ),
        ("lr", "1", r"unknown override key 'lr' \(did you mean model\.discriminator\.lr\?\)"),
        ("model", "1", r"unknown override key 'model'"),  # a sub-config is no value
        ("model.discriminator.steps", "many", r"override model\.discriminator\.steps='many': expected int"),
        ("model.discriminator.lr", "inf", r"expected a finite number"),
        ("model.discriminator.on", "maybe", r"expected a boolean \(true/false\)"),
        ("model.mode", "c", r"expected one of"),
        ("model.discriminator.steps", 1.5, r"expected int"),
    ],
)
def test_override_refuses_bad_keys_and_values(key, text, message):
    with pytest.raises(UserError, match=message):
        typed.override(Outer, key, text)


def test_override_help_and_excluded_keys():
    with pytest.raises(UserError, match=r"unknown override key 'name'.*; see the list$"):
        typed.override(Outer, "name", "x", exclude=("name",), help="see the list")
    assert "name" not in typed.leaf_fields(Outer, exclude=("name",))
    assert typed.leaf_fields(Outer)["model.discriminator.lr"] is float


def test_replace_rebuilds_the_path_and_keeps_the_rest():
    o = Outer(name="x", model=Middle(Inner(steps=5), "b"))
    r = typed.replace(o, {"model.discriminator.lr": 0.5, "sizes": (1,)})
    assert r.model.discriminator == Inner(lr=0.5, steps=5)
    assert (r.model.mode, r.sizes, r.name) == ("b", (1,), "x")
    assert o.model.discriminator.lr == 0.1  # the original is untouched


def test_convert_parses_one_value_and_can_let_non_finite_floats_through():
    assert typed.convert(tuple[int, ...], "3,4", "--sizes") == (3, 4)
    assert typed.convert(int | None, "none", "--n") is None
    assert typed.convert(float, "inf", "--rate", finite=False) == float("inf")
    with pytest.raises(ValueError, match=r"^--rate='inf': expected a finite number$"):
        typed.convert(float, "inf", "--rate", error=ValueError)


def test_every_recipe_and_model_config_round_trips_through_json_and_override_text():
    import json

    from innon.model import Human0Config, get_config, list_configs
    from innon.train.recipes import TrainRecipe, apply_overrides, get_recipe, list_recipes, override_keys

    for name in list_configs():
        cfg = get_config(name)
        assert Human0Config.from_dict(json.loads(cfg.to_json())) == cfg, name
    keys = override_keys()
    assert "model.discriminator.loss_weight" in keys and "name" not in keys
    for name in list_recipes():
        r = get_recipe(name)
        assert TrainRecipe.from_dict(json.loads(r.to_json())) == r, name
        # every key's value written as command-line text reads back as the same value
        text = {}
        for k in keys:
            v = r
            for part in k.split("."):
                v = getattr(v, part)
            if isinstance(v, tuple):  # a comma-separated list on the command line
                text[k] = ",".join(repr(x) if isinstance(x, float) else str(x) for x in v)
            else:
                text[k] = repr(v) if isinstance(v, float) else str(v)
        assert apply_overrides(r, text) == r, name
