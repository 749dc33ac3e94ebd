"""innon.atomic: the one atomic-write helper every stage uses."""

from __future__ import annotations

import numpy as np
import pytest

from innon.atomic import atomic_target, temporary_path, write_bytes, write_text


def test_writes_replace_whole_files_and_leave_no_temporary(tmp_path):
    p = tmp_path / "sub" / "a.json"
    write_text(p, "old")
    write_bytes(p, b"new")
    assert p.read_bytes() == b"new"
    assert sorted(x.name for x in p.parent.iterdir()) == ["a.json"]


def test_a_failed_write_keeps_the_old_file_and_removes_its_temporary(tmp_path):
    p = tmp_path / "a.npz"
    write_text(p, "old")
    with pytest.raises(RuntimeError), atomic_target(p) as tmp:
        tmp.write_text("half")
        assert tmp == temporary_path(p) and tmp.name.startswith(".a.npz.tmp-")
        raise RuntimeError("killed mid-write")
    assert p.read_text() == "old" and sorted(x.name for x in tmp_path.iterdir()) == ["a.npz"]
    # a writer that needs a file object (np.savez would add ".npz" to a path) gets the exact name
    with atomic_target(p) as tmp, open(tmp, "wb") as f:
        np.savez(f, x=np.arange(3))
    assert np.load(p)["x"].tolist() == [0, 1, 2] and sorted(x.name for x in tmp_path.iterdir()) == ["a.npz"]
