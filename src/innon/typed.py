"""Typed configs from plain data: one builder for frozen dataclasses, one parser for dotted overrides.

:func:`build` makes any (frozen) dataclass from a mapping, as JSON or YAML gives it: nested
dataclasses, ``tuple[X, ...]`` and fixed tuples, ``dict[str, X]``, ``Literal``, ``X | None``, enums,
``str``/``int``/``float``/``bool``/``Path``, each checked strictly (a bool is no int, a string no
number, floats finite) and named by its path (``recipe.model.lr``). Unknown keys are refused with a
suggestion (:func:`innon.errors.check_keys`), missing required fields are named. A dataclass with a
registry (a ``from_name(name)`` classmethod, as ``Human0Config`` has) is also read from its name:
``model: mini`` in a file, ``--model mini`` on the command line.

:func:`override` reads one ``dotted.key`` and its value (command-line text, or an already typed
value) against a dataclass type at any depth, and :func:`replace` applies such values to an
instance, rebuilding the nested dataclasses on the path. Every config loader and override parser
of the package goes through these (``Human0Config.from_dict``, ``TrainRecipe.from_dict``, the
training overrides), so a config reads the same from a file, a recipe or the command line.

Import-light (standard library and :mod:`innon.errors` only): every stage may import it.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from innon.errors import UserError, suggest, unknown_key

T = TypeVar("T")
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


def build(
    cls: type[T], data: Any, where: str = "config", *, error: type[Exception] = UserError, sep: str = "."
) -> T:
    """``cls`` from ``data`` (a mapping, recursively): strict types, unknown keys refused with a
    suggestion, missing fields named. ``where`` names the source (a file, ``recipe``); nested
    fields are named ``where + sep + field`` (``config.vision``).

    Each error also carries its parts, for callers with their own message format
    (``innon.robots.config``): ``.path``, the dotted path of the field at fault (a missing field's
    own path), and ``.problem``, what is wrong with it (``missing``, ``expected int, got 'x'``)."""
    return _value(cls, data, where, error, sep, text=False)


def convert(
    tp: Any, value: Any, where: str, *, error: type[Exception] = UserError, finite: bool = True
) -> Any:
    """One value of type ``tp``: text (``"1e-4"``, ``"true"``, ``"a,b"``) is parsed, anything else
    checked as :func:`build` checks it. Errors read ``{where}={value!r}: expected ...``.
    ``finite=False`` lets ``nan``/``inf`` through (the CLI refuses them later, naming the flag)."""
    return _value(tp, value, where, error, ".", text=isinstance(value, str), finite=finite)


def leaf_fields(cls: type, prefix: str = "", exclude: Iterable[str] = ()) -> dict[str, Any]:
    """Every dotted key of ``cls`` that holds a value, with its type (nested dataclasses flattened
    to any depth). ``exclude``: dotted keys (or whole sub-configs) left out."""
    return {k: tp for k, tp, sub in _fields(cls, prefix, set(exclude)) if not sub}


def named_fields(cls: type, prefix: str = "", exclude: Iterable[str] = ()) -> dict[str, Any]:
    """Every dotted key of ``cls`` whose whole sub-config can be given by a registry name (its
    dataclass has ``from_name``), with that dataclass (``{"model": Human0Config}``)."""
    return {k: tp for k, tp, sub in _fields(cls, prefix, set(exclude)) if sub and hasattr(tp, "from_name")}


def _fields(cls: type, prefix: str, exclude: set[str]) -> Iterable[tuple[str, Any, bool]]:
    """(dotted key, type, is a sub-config) of every field of ``cls`` at any depth, outside ``exclude``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key, tp = prefix + f.name, hints[f.name]
        if key in exclude:
            continue
        sub = isinstance(tp, type) and dataclasses.is_dataclass(tp)
        yield key, tp, sub
        if sub:
            yield from _fields(tp, key + ".", exclude)


def override(
    cls: type,
    key: str,
    value: Any,
    *,
    where: str = "override",
    error: type[Exception] = UserError,
    exclude: Iterable[str] = (),
    help: str = "",
) -> Any:
    """The typed value of the dotted ``key`` of ``cls`` (any depth) from ``value`` (text or typed).

    An unknown key names the keys with the same last part (``lr`` -> ``optim.lr``), else the
    closest spellings; ``help`` is appended (``see `innon train --list --keys```)."""
    keys = leaf_fields(cls, exclude=exclude) | named_fields(cls, exclude=exclude)
    if key not in keys:
        leaf = key.split(".")[-1]
        close = [c for c in keys if c.split(".")[-1] == leaf]
        hint = f" (did you mean {', '.join(close)}?)" if close else suggest(key, keys)
        raise error(f"unknown {where} key {key!r}{hint}" + (f"; {help}" if help else ""))
    return convert(keys[key], value, f"{where} {key}", error=error)


def replace(obj: T, values: Mapping[str, Any]) -> T:
    """``obj`` with the dotted keys of ``values`` replaced (already typed: see :func:`override`);
    the dataclasses on each key's path are rebuilt with ``dataclasses.replace``. A whole sub-config
    and keys inside it (``model`` and ``model.lr``) compose: the keys apply to the new one."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, v in values.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = v
        else:
            top[head] = v
    for head, sub in nested.items():
        top[head] = replace(top[head] if head in top else getattr(obj, head), sub)
    return dataclasses.replace(obj, **top)  # type: ignore[type-var]


# ---------------------------------------------------------------------------------------------


def _name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _required(f: dataclasses.Field) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


_NO_VALUE = object()


def _fail(error: type[Exception], path: str, problem: str, value: Any = _NO_VALUE) -> Exception:
    """``error("{path}: {problem}")``, or ``error("{path}={value!r}: {problem}")`` given the value,
    with ``.path`` and ``.problem`` (value included) kept on it (see :func:`build`)."""
    given = value is not _NO_VALUE
    e = error(f"{path}={value!r}: {problem}" if given else f"{path}: {problem}")
    e.path = path  # type: ignore[attr-defined]
    e.problem = f"{problem}, got {value!r}" if given else problem  # type: ignore[attr-defined]
    return e


def _value(
    tp: Any, v: Any, path: str, error: type[Exception], sep: str, text: bool, finite: bool = True
) -> Any:
    if tp is Any:
        return v
    origin, args = get_origin(tp), get_args(tp)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(v, tp):
            return v
        if isinstance(v, str) and hasattr(tp, "from_name"):
            try:
                return tp.from_name(v)
            except (KeyError, ValueError) as e:
                raise _fail(error, path, str(e.args[0] if e.args else e), v) from None
        if not isinstance(v, Mapping):
            raise _fail(error, path, f"expected a mapping, got {v!r}")
        fields = dataclasses.fields(tp)
        names = [f.name for f in fields]
        for key in v:
            if key not in names:
                raise _fail(error, path, unknown_key(key, names))
        hints = typing.get_type_hints(tp)
        kw = {}
        for f in fields:
            if f.name in v:
                kw[f.name] = _value(hints[f.name], v[f.name], f"{path}{sep}{f.name}", error, sep, False)
            elif _required(f):
                e = _fail(error, path, f"missing field {f.name!r}")
                e.path, e.problem = f"{path}{sep}{f.name}", "missing"  # type: ignore[attr-defined]
                raise e
        return tp(**kw)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        if text and type(None) in args and v.lower() in ("none", "null"):
            return None
        options = [a for a in args if a is not type(None)]
        for i, a in enumerate(options):
            try:
                return _value(a, v, path, error, sep, text, finite)
            except error:
                if i == len(options) - 1:
                    raise
        raise AssertionError("unreachable: a union has a member")
    if origin is Literal:
        for choice in args:
            if (v == choice and type(v) is type(choice)) or (
                text and not isinstance(choice, str) and v == str(choice)
            ):
                return choice
        raise _fail(error, path, f"expected one of {args}", v)
    if origin is tuple:
        if text:
            v = [s.strip() for s in v.split(",")] if v.strip() else []
        if not isinstance(v, list | tuple):
            raise _fail(error, path, "expected a list", v)
        if len(args) == 2 and args[1] is Ellipsis:
            items = [args[0]] * len(v)
        else:
            items = list(args)
            if len(v) != len(items):
                raise _fail(error, path, f"expected {len(items)} values", v)
        return tuple(
            _value(a, x, f"{path}[{i}]", error, sep, text, finite) for i, (a, x) in enumerate(zip(items, v))
        )
    if origin in (dict, Mapping):
        if not isinstance(v, Mapping):
            raise _fail(error, path, f"expected a mapping, got {v!r}")
        kt, vt = args or (Any, Any)
        return {
            _value(kt, k, path, error, sep, isinstance(k, str)): _value(
                vt, x, f"{path}{sep}{k}", error, sep, False
            )
            for k, x in v.items()
        }
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(v, tp):
            return v
        for m in tp:
            if v == m.value or v == m.name:
                return m
        raise _fail(error, path, f"expected one of {tuple(m.value for m in tp)}", v)
    if tp is bool:
        if isinstance(v, bool):
            return v
        if text and v.lower() in _TRUE + _FALSE:
            return v.lower() in _TRUE
        raise _fail(error, path, "expected a boolean (true/false)", v)
    if tp is int:
        if text:
            try:
                return int(v)
            except ValueError:
                pass
        elif isinstance(v, int) and not isinstance(v, bool):
            return v
        raise _fail(error, path, "expected int", v)
    if tp is float:
        if text:
            try:
                x = float(v)
            except ValueError:
                raise _fail(error, path, "expected float", v) from None
        elif isinstance(v, int | float) and not isinstance(v, bool):
            x = float(v)
        else:
            raise _fail(error, path, "expected float", v)
        if finite and not math.isfinite(x):  # float() takes "nan" and "inf"
            raise _fail(error, path, "expected a finite number", v)
        return x
    if tp is str:
        if isinstance(v, str):
            return v
        raise _fail(error, path, "expected str", v)
    if tp is Path:
        if isinstance(v, str | Path):
            return Path(v)
        raise _fail(error, path, "expected a path", v)
    raise TypeError(f"{path}: unsupported config type {_name(tp)}")
