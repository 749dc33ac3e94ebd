"""Reading a checkpoint's files (``config.json``, ``*.safetensors``, ``tokenizer.json``).

Every failure (missing, zero bytes, truncated, not JSON, an unknown or missing config field) is a
:class:`ModelFileError` naming the file and the field, so ``innon serve`` / ``innon probe`` print one
line instead of a safetensors or tokenizers traceback.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

from innon.errors import UserError

from .config import Human0Config


class ModelFileError(UserError, ValueError):
    """A checkpoint file that cannot be read; the message names the file and the field."""


def read_json(path: str | Path) -> dict[str, Any]:
    """A JSON object from ``path``."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ModelFileError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{path}: cannot be read ({e})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ModelFileError(
            f"{path}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})"
        ) from None
    if not isinstance(d, dict):
        raise ModelFileError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def read_config(path: str | Path, meta: dict[str, Any] | None = None) -> Human0Config:
    """The model config of a ``config.json`` (``{"format", "config": {...}}`` or the bare config);
    ``meta``: the file's content when already read."""
    meta = read_json(path) if meta is None else meta
    d = meta.get("config", meta)
    if not isinstance(d, dict):
        raise ModelFileError(f"{path}: field 'config': expected an object, got {type(d).__name__}")
    try:
        return Human0Config.from_dict(d, where=f"{path}: config")
    except (TypeError, ValueError, KeyError) as e:
        message = str(e)
        raise ModelFileError(message if message.startswith(str(path)) else f"{path}: {message}") from None


def check_safetensors(path: str | Path) -> None:
    """Raise unless ``path`` is a whole safetensors file (header readable, every tensor inside the
    file): catches zero-byte and truncated copies without reading the weights."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: weights file missing")
    size = path.stat().st_size
    if size == 0:
        raise ModelFileError(f"{path}: empty (0 bytes): an interrupted copy or save?")
    problem = ""
    with open(path, "rb") as f:
        head = f.read(8)
        n = struct.unpack("<Q", head)[0] if len(head) == 8 else -1
        if n < 0 or 8 + n > size:
            problem = f"header of {n} bytes does not fit the {size}-byte file"
        else:
            try:
                header = json.loads(f.read(n))
                end = max(
                    (int(v["data_offsets"][1]) for k, v in header.items() if k != "__metadata__"), default=0
                )
            except (ValueError, KeyError, TypeError, IndexError) as e:
                problem = f"unreadable header ({e})"
            else:
                if 8 + n + end > size:
                    problem = f"tensors end at byte {8 + n + end}, the file has {size}"
    if problem:
        raise ModelFileError(f"{path}: not a whole safetensors file (truncated or corrupt): {problem}")


def load_safetensors(path: str | Path, device: str = "cpu") -> dict[str, Any]:
    """The tensors of a safetensors file, after :func:`check_safetensors`."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    check_safetensors(path)
    try:
        return load_file(str(path), device=str(device))
    except (SafetensorError, OSError) as e:
        raise ModelFileError(f"{path}: not a readable safetensors file: {e}") from None


def load_tokenizer(path: str | Path):
    """A ``tokenizers.Tokenizer`` from a ``tokenizer.json``."""
    from tokenizers import Tokenizer

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: missing")
    try:
        return Tokenizer.from_file(str(path))
    except Exception as e:  # tokenizers raises a bare Exception for any malformed file
        raise ModelFileError(f"{path}: not a readable tokenizer.json ({e})") from None
