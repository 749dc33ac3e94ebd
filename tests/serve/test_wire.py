"""The wire format: byte-compatible with openpi's msgpack_numpy, and never unpickles."""

from __future__ import annotations

import pickle

import msgpack
import numpy as np
import pytest
from openpi_client import msgpack_numpy as openpi_msgpack

from innon.serve import wire


def test_packb_is_byte_identical_to_openpi():
    obj = {
        "actions": np.arange(12, dtype=np.float32).reshape(3, 4),
        "mask": np.array([True, False]),
        "n": np.int64(3),
        "x": np.float32(1.5),
        "names": ["a", "b"],
        "nested": {"t": np.zeros((0, 2), np.float64)},
    }
    assert wire.packb(obj) == openpi_msgpack.packb(obj)
    back = openpi_msgpack.unpackb(wire.packb(obj))
    np.testing.assert_array_equal(back["actions"], obj["actions"])
    assert back["n"] == 3 and back["names"] == ["a", "b"]


@pytest.mark.parametrize("dtype", ["<f4", ">f8", "|u1", "|b1", "<i2", ">u4", "<f2"])
def test_unpackb_decodes_openpi_arrays_of_plain_dtypes(dtype):
    a = (np.arange(6) % 2).astype(np.dtype(dtype)).reshape(2, 3)
    out = wire.unpackb(openpi_msgpack.packb({"a": a}))["a"]
    assert out.dtype.isnative and out.dtype.kind == a.dtype.kind and out.shape == (2, 3)
    np.testing.assert_array_equal(out, a)


def _arr(dtype="<f4", shape=(2,), data=b"\0" * 8):
    return {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": list(shape)}


@pytest.mark.parametrize(
    "bad",
    [
        _arr(dtype="|O"),
        _arr(dtype="|V8"),
        _arr(dtype="<U2"),
        _arr(dtype=[("a", "<f4")]),
        _arr(dtype="<c8"),
        _arr(shape=(3,)),  # wrong byte count
        _arr(shape=(-1,)),
        _arr(shape=(2.0,)),
        _arr(shape=(1,) * 9),
        _arr(shape=(10**9, 10**9)),  # claims exabytes
        _arr(data="text"),
        {b"__npgeneric__": True, b"data": b"xx", b"dtype": "<f4"},
        {b"__npgeneric__": True, b"data": 300, b"dtype": "|u1"},
    ],
)
def test_unpackb_rejects_unsafe_or_inconsistent_arrays(bad):
    with pytest.raises(wire.WireError):
        wire.unpackb(msgpack.packb({"a": bad}, use_bin_type=True))


class _Boom:
    """Unpickling this writes a marker file: proof that pickle ran."""

    marker = None

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_pickled_object_arrays_are_refused_without_unpickling(tmp_path):
    _Boom.marker = tmp_path / "unpickled"
    payload = pickle.dumps(np.array([_Boom()], dtype=object))
    # lebedov/msgpack-numpy's object-array format, and openpi's format with an object dtype.
    for msg in (
        {b"nd": True, b"type": "|O", b"kind": b"O", b"shape": [1], b"data": payload},
        _arr(dtype="|O", shape=(1,), data=payload),
        {"observation/state": msgpack.ExtType(1, payload)},
    ):
        with pytest.raises(wire.WireError):
            wire.unpackb(msgpack.packb({"x": msg}, use_bin_type=True))
    assert not _Boom.marker.exists()


@pytest.mark.parametrize(
    "data",
    [b"", b"\xc1", b"\x92\x01", msgpack.packb({"a": 1}) + b"\x00", "text", None, b"\xdd\xff\xff\xff\xff"],
)
def test_unpackb_rejects_garbage(data):
    with pytest.raises(wire.WireError):
        wire.unpackb(data)


def test_limits_bound_containers_and_arrays():
    limits = wire.WireLimits(max_array_bytes=100, max_container_len=10)
    with pytest.raises(wire.WireError):
        wire.unpackb(wire.packb({"a": np.zeros(26, np.float32)}), limits)
    with pytest.raises(wire.WireError):
        wire.unpackb(wire.packb(list(range(11))), limits)
    assert wire.unpackb(wire.packb({"a": np.zeros(25, np.float32)}), limits)["a"].shape == (25,)
