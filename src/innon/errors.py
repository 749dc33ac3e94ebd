"""Errors in what the user gave (a file, a flag, a config), and strict config keys.

A stage's error for bad input derives from :class:`UserError`; ``innon.cli.main`` prints such an
error as one line on stderr and exits with code 2 instead of showing a traceback. Anything else
escaping a command is a bug and keeps its traceback. Import-light (no third-party modules), so
every stage may import it.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from typing import Any


class UserError(Exception):
    """Bad input from the user: the message names the file (or flag) and the field."""


def suggest(key: str, known: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest known names, or ``""``."""
    close = difflib.get_close_matches(key, list(known), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def check_keys(
    d: Mapping[str, Any], known: Iterable[str], where: str, error: type[Exception] = UserError
) -> None:
    """Raise ``error`` naming ``where`` and the first unknown key of ``d``, with a suggestion."""
    known = list(known)
    for key in d:
        if key not in known:
            raise error(f"{where}: {unknown_key(key, known)}")


def unknown_key(key: Any, known: Iterable[str]) -> str:
    """The problem :func:`check_keys` reports: ``unknown key 'x' (did you mean 'y'?); known: a, b``."""
    known = list(known)
    return f"unknown key {key!r}{suggest(str(key), known)}; known: {', '.join(known)}"
