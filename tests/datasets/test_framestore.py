"""The loader's frame cache: built once, reused without reading data files, renewed when the
dataset changes, outside datasets innon did not write; and the open-at-scale benchmark's path."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from benchmarks import loader_scale

from innon.datasets.framestore import RECORD, FrameStore, cache_dir
from innon.datasets.loader import LoaderConfig, LoaderError, MixtureDataset

from .conftest_pipeline import HUMAN_EPISODES, ROBOT_EPISODES, write_dataset

EVAL = LoaderConfig(action_horizon=8, train=False, normalization="quantile", verify_videos=False)


def _samples(ds, n=None):
    return [
        {k: v for k, v in ds[i].items() if isinstance(v, torch.Tensor) and "images" not in k}
        for i in range(n or len(ds))
    ]


def test_the_cache_is_built_once_and_reused_without_the_data_files(tmp_path):
    root = tmp_path / "human"
    write_dataset(root, HUMAN_EPISODES)
    first = _samples(MixtureDataset.from_paths([root], EVAL))
    caches = list((root / ".innon" / "cache").glob("frames-*.npy"))
    assert len(caches) == 1 and caches[0].stat().st_size > RECORD.itemsize * 17
    shutil.rmtree(root / "data")  # an open with the cache in place reads no data file
    again = _samples(MixtureDataset.from_paths([root], EVAL))
    for a, b in zip(first, again):
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, equal_nan=True)
    # A copy of the dataset (another path) gets its own cache, built from its own data files.
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    with pytest.raises(
        LoaderError, match=r"copy: episode 0: .*data/chunk-000/file-000.parquet: file: missing"
    ):
        MixtureDataset.from_paths([copy], EVAL)
    assert not list((copy / ".innon" / "cache").glob(".frames-*.tmp-*"))  # nothing half written


def test_a_killed_builds_temporary_is_removed_by_the_next_build(tmp_path):
    root = tmp_path / "human"
    write_dataset(root, HUMAN_EPISODES)
    MixtureDataset.from_paths([root], EVAL)
    folder = root / ".innon" / "cache"
    (cache,) = folder.glob("frames-*.npy")
    cache.unlink()
    dead = folder / f".{cache.name}.tmp-999999"  # what a build killed mid-write leaves
    dead.write_bytes(b"\0" * 4096)
    other = folder / ".frames-0123456789abcdef0123.npy.tmp-999999"  # another fingerprint's: not ours
    other.write_bytes(b"x")
    MixtureDataset.from_paths([root], EVAL)
    assert cache.is_file() and not dead.exists() and other.exists()


def test_a_reassembled_dataset_gets_a_new_cache_and_the_old_one_goes(tmp_path):
    root = tmp_path / "robot"
    write_dataset(root, ROBOT_EPISODES)
    MixtureDataset.from_paths([root], EVAL)
    (old,) = (root / ".innon" / "cache").glob("frames-*.npy")
    from innon.datasets.assembly import finalize

    finalize(root, lock=True)  # rewrites the episode tables
    ds = MixtureDataset.from_paths([root], EVAL)
    (new,) = (root / ".innon" / "cache").glob("frames-*.npy")
    assert new != old and not old.exists() and len(_samples(ds, 3)) == 3


def test_datasets_innon_did_not_write_are_cached_in_the_user_cache(tmp_path, monkeypatch):
    root = tmp_path / "theirs"
    write_dataset(root, ROBOT_EPISODES)
    shutil.rmtree(root / ".innon")  # as if LeRobot had written it
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    ds = MixtureDataset.from_paths([root], EVAL)
    assert not (root / ".innon").exists()
    where = cache_dir(root)
    assert where.is_relative_to(tmp_path / "xdg") and len(list(where.glob("frames-*.npy"))) == 1
    store = ds.sources[0].frames
    rec = store.read(0, 3)
    assert rec.dtype == RECORD and rec.flags.writeable
    clone = FrameStore.__new__(FrameStore)
    clone.__setstate__(store.__getstate__())  # as a spawned worker receives it
    np.testing.assert_array_equal(clone.read(0, 3).view(np.uint8), rec.view(np.uint8))
    with pytest.raises(IndexError):
        store.read(0, store.rows + 1)


def test_the_open_at_scale_benchmark_runs(tmp_path, capsys):
    out = loader_scale.main(
        ["--episodes", "2000", "--frames", "20", "--workers", "2", "--hours", "5", "--root", str(tmp_path)]
    )
    text = capsys.readouterr().out
    assert "2 DataLoader workers" in text and "5 h mixture" in text
    assert out["open"]["episodes"] == 2000 and len(out["workers"]["workers"]) == 2
    assert max(w["VmRSS"] for w in out["big_workers"]["workers"]) < 2048
