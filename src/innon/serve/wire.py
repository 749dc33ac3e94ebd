"""openpi's wire format (msgpack with numpy arrays), decoded without ever unpickling.

openpi's ``msgpack_numpy`` encodes an array as a map
``{b"__ndarray__": True, b"data": <bytes>, b"dtype": "<f4", b"shape": [..]}`` and a numpy scalar
as ``{b"__npgeneric__": True, b"data": <python scalar>, b"dtype": ".."}``. Encoding here is
byte-compatible with it, so openpi's client decodes our replies unchanged. Decoding is our own:
only plain numeric/bool dtypes, a size-checked buffer and bounded container sizes are accepted;
anything else (object arrays, structured dtypes, msgpack ext types, lebedov's msgpack-numpy
pickle format) raises :class:`WireError` — the bytes are never handed to pickle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack
import numpy as np

_KINDS_SIZES = {"b": (1,), "u": (1, 2, 4, 8), "i": (1, 2, 4, 8), "f": (2, 4, 8)}
# Every plain dtype string numpy's `dtype.str` can produce for these kinds, in both byte orders.
ALLOWED_DTYPES: frozenset[str] = frozenset(
    f"{order}{kind}{size}"
    for kind, sizes in _KINDS_SIZES.items()
    for size in sizes
    for order in (("|",) if size == 1 else ("<", ">"))
)


class WireError(ValueError):
    """A message that is not a well-formed openpi msgpack-numpy message."""


@dataclass(frozen=True)
class WireLimits:
    """Bounds on what one decoded message may contain (the websocket layer bounds the bytes)."""

    max_array_bytes: int = 64 * 2**20
    max_ndim: int = 8
    max_container_len: int = 4096
    max_str_len: int = 1 << 20
    # Whole-message bounds, checked on the raw bytes before anything is decoded: msgpack spends 1
    # byte on a small int or an empty list that Python stores in 28-56, so a 30 MB message of
    # nested lists would inflate to gigabytes. An openpi observation has a few dozen objects.
    max_objects: int = 65536
    max_depth: int = 16


def _pack_default(obj):
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in ("V", "O", "c", "U", "S", "M", "m"):
        raise TypeError(f"cannot send numpy dtype {obj.dtype} over the wire")
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return {b"__ndarray__": True, b"data": arr.tobytes(), b"dtype": arr.dtype.str, b"shape": arr.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send {type(obj).__name__} over the wire")


def packb(obj) -> bytes:
    """Encode exactly as openpi's ``msgpack_numpy.packb``."""
    return msgpack.packb(obj, default=_pack_default, use_bin_type=True)


def _dtype(value, where: str) -> np.dtype:
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    if not isinstance(value, str) or value not in ALLOWED_DTYPES:
        raise WireError(f"{where}: dtype {value!r} is not allowed (plain bool/int/uint/float only)")
    return np.dtype(value)


def _decode_array(obj: dict, limits: WireLimits) -> np.ndarray:
    dtype = _dtype(obj.get(b"dtype"), "ndarray")
    shape = obj.get(b"shape")
    data = obj.get(b"data")
    if not isinstance(shape, list | tuple) or len(shape) > limits.max_ndim:
        raise WireError(f"ndarray: shape must be a list of at most {limits.max_ndim} integers, got {shape!r}")
    if not all(type(s) is int and 0 <= s for s in shape):
        raise WireError(f"ndarray: shape entries must be non-negative integers, got {shape!r}")
    if not isinstance(data, bytes):
        raise WireError(f"ndarray: data must be bytes, got {type(data).__name__}")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > limits.max_array_bytes:
        raise WireError(f"ndarray: {nbytes} bytes exceeds the limit of {limits.max_array_bytes}")
    if len(data) != nbytes:
        raise WireError(f"ndarray: shape {tuple(shape)} of {dtype} needs {nbytes} bytes, got {len(data)}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape)
    return arr if dtype.isnative else arr.astype(dtype.newbyteorder("="))


def _decode_generic(obj: dict):
    dtype = _dtype(obj.get(b"dtype"), "npgeneric")
    value = obj.get(b"data")
    if type(value) not in (bool, int, float):
        raise WireError(f"npgeneric: data must be a bool/int/float, got {type(value).__name__}")
    try:
        return dtype.type(value)
    except (OverflowError, ValueError) as e:
        raise WireError(f"npgeneric: {value!r} does not fit {dtype}") from e


# msgpack type bytes -> (kind, width): "skip" n bytes, "str"/"bin" with a width-byte length,
# "array"/"map" with a width-byte count, "ext" refused (see the msgpack spec's format table).
_HEADERS: dict[int, tuple[str, int]] = {
    0xC0: ("skip", 0), 0xC2: ("skip", 0), 0xC3: ("skip", 0),
    0xC4: ("bin", 1), 0xC5: ("bin", 2), 0xC6: ("bin", 4),
    0xC7: ("ext", 0), 0xC8: ("ext", 0), 0xC9: ("ext", 0),
    0xCA: ("skip", 4), 0xCB: ("skip", 8),
    0xCC: ("skip", 1), 0xCD: ("skip", 2), 0xCE: ("skip", 4), 0xCF: ("skip", 8),
    0xD0: ("skip", 1), 0xD1: ("skip", 2), 0xD2: ("skip", 4), 0xD3: ("skip", 8),
    0xD4: ("ext", 0), 0xD5: ("ext", 0), 0xD6: ("ext", 0), 0xD7: ("ext", 0), 0xD8: ("ext", 0),
    0xD9: ("bin", 1), 0xDA: ("bin", 2), 0xDB: ("bin", 4),
    0xDC: ("array", 2), 0xDD: ("array", 4), 0xDE: ("map", 2), 0xDF: ("map", 4),
}  # fmt: skip


def check_structure(data, limits: WireLimits = WireLimits()) -> int:
    """Walk the msgpack headers of ``data`` without building anything; return the object count.

    Raises :class:`WireError` when the message holds more than ``max_objects`` objects or nests
    deeper than ``max_depth``, before a single object is allocated. Costs one step per object
    (stops at the limit); strings and binaries are skipped by their length.
    """
    buf = memoryview(data).cast("B")
    n, pos, objects = len(buf), 0, 0
    pending = [1]  # items still to read at each open container level
    while pending:
        if pending[-1] == 0:
            pending.pop()
            continue
        pending[-1] -= 1
        if pos >= n:
            raise WireError("not a valid msgpack message: truncated")
        objects += 1
        if objects > limits.max_objects:
            raise WireError(
                f"more than {limits.max_objects} msgpack objects in one message (refused before decoding)"
            )
        b = buf[pos]
        pos += 1
        if b <= 0x7F or b >= 0xE0:  # positive / negative fixint
            continue
        if b <= 0x8F:  # fixmap
            count = 2 * (b & 0x0F)
        elif b <= 0x9F:  # fixarray
            count = b & 0x0F
        elif b <= 0xBF:  # fixstr
            pos += b & 0x1F
            continue
        else:
            kind, width = _HEADERS.get(b, ("invalid", 0))
            if kind == "invalid":
                raise WireError(f"not a valid msgpack message: byte 0x{b:02x} at offset {pos - 1}")
            if kind == "ext":
                raise WireError("msgpack extension types are not accepted")
            if kind == "skip":
                pos += width
                continue
            if pos + width > n:
                raise WireError("not a valid msgpack message: truncated")
            size = int.from_bytes(buf[pos : pos + width], "big")
            pos += width
            if kind == "bin":
                pos += size
                continue
            count = size if kind == "array" else 2 * size
        if count:
            if len(pending) > limits.max_depth:
                raise WireError(f"msgpack containers nested deeper than {limits.max_depth} levels")
            pending.append(count)
    return objects


def unpackb(data: bytes, limits: WireLimits = WireLimits()):
    """Decode one message; raises :class:`WireError` on anything malformed or unsafe."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"expected a binary message, got {type(data).__name__}")
    check_structure(data, limits)

    def hook(obj: dict):
        if b"__ndarray__" in obj:
            return _decode_array(obj, limits)
        if b"__npgeneric__" in obj:
            return _decode_generic(obj)
        if b"nd" in obj or b"__pickle__" in obj:
            # lebedov/msgpack-numpy's format, which unpickles object arrays: refused outright.
            raise WireError("msgpack-numpy 'nd' arrays are not accepted; use openpi's msgpack_numpy")
        return obj

    def ext_hook(code, _data):
        raise WireError(f"msgpack extension type {code} is not accepted")

    n = limits.max_container_len
    try:
        return msgpack.unpackb(
            data,
            object_hook=hook,
            ext_hook=ext_hook,
            raw=False,
            strict_map_key=False,
            max_str_len=limits.max_str_len,
            max_bin_len=limits.max_array_bytes,
            max_array_len=n,
            max_map_len=n,
            max_ext_len=0,
        )
    except WireError:
        raise
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError, TypeError) as e:
        raise WireError(f"not a valid msgpack message: {type(e).__name__}: {e}") from None
    except Exception as e:  # msgpack raises a few odd types on truncated input
        raise WireError(f"not a valid msgpack message: {type(e).__name__}: {e}") from None
