"""The writer's files against a dataset written by LeRobot 0.6.1 itself (../shared/examples)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from innon.datasets.lerobot import (
    HEAD_IMAGE,
    DatasetError,
    EpisodeData,
    LeRobotDataset,
    LeRobotWriter,
)
from innon.space.example import example_sequence


def episode(T: int, task: str, embodiment: str = "human", seed: int = 0) -> EpisodeData:
    vec, mask = example_sequence(T + 1, seed=seed).to_flat()
    rng = np.random.default_rng(seed)
    kp = rng.uniform(0, 240, (T, 24)).astype(np.float32)
    kp[::3, :4] = np.nan
    mask = np.asarray(mask).copy()
    mask[:, 27:42] = embodiment == "human"  # e.g. a gripper robot has no fingertips
    return EpisodeData(
        state=vec[:-1].astype(np.float32),
        state_mask=mask[:-1],
        action=vec[1:].astype(np.float32),
        action_mask=mask[1:],
        keypoints_2d=kp,
        timestamps=np.arange(T) / 30.0,
        images={HEAD_IMAGE: rng.integers(0, 255, (T, 240, 320, 3), dtype=np.uint8)},
        task=task,
        embodiment=embodiment,
        source="unit",
        original_file=f"ep{seed}.hdf5",
    )


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    eps = [episode(6, "pick", seed=0), episode(4, "place", "g1_inspire", seed=1), episode(5, "pick", seed=2)]
    with LeRobotWriter(root, fps=30, robot_type="mixed") as w:
        assert [w.add_episode(e) for e in eps] == [0, 1, 2]
    return root, eps


@pytest.fixture(scope="module")
def sample(shared_dir):
    d = shared_dir / "examples" / "lerobot_v3_sample"
    if not d.is_dir():
        pytest.skip(f"LeRobot sample not found at {d}")
    return d


def _types(obj):
    if isinstance(obj, dict):
        return {k: _types(v) for k, v in obj.items()}
    return type(obj).__name__


def test_info_json_matches_lerobot(written, sample):
    root, _ = written
    ours = json.loads((root / "meta/info.json").read_text())
    ref = json.loads((sample / "meta/info.json").read_text())
    assert set(ours) == set(ref)
    for k in ref:
        if k != "features":
            assert type(ours[k]) is type(ref[k]), k
    for k in ("data_path", "video_path", "codebase_version", "chunks_size"):
        assert ours[k] == ref[k]
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert ours["features"][k] == ref["features"][k]
    ov, rv = ours["features"][HEAD_IMAGE], ref["features"][HEAD_IMAGE]
    assert set(ov) == set(rv) and ov["names"] == rv["names"] and ov["shape"] == [240, 320, 3]
    # Same keys and types; x264's preset is a name (svtav1's a number) and our extra options are not empty.
    ot, rt = _types(ov["info"]), _types(rv["info"])
    assert set(ot) == set(rt)
    assert {k: v for k, v in ot.items() if k not in ("video.preset", "video.extra_options")} == {
        k: v for k, v in rt.items() if k not in ("video.preset", "video.extra_options")
    }
    assert isinstance(ov["info"]["video.extra_options"], dict)
    assert set(ours["features"]["observation.state"]) == set(ref["features"]["observation.state"])
    assert ours["total_episodes"] == 3 and ours["total_frames"] == 15 and ours["splits"] == {"train": "0:3"}


def test_parquet_schemas_match_lerobot(written, sample):
    root, _ = written
    ref_data = pq.read_schema(sample / "data/chunk-000/file-000.parquet")
    ours = pq.read_schema(root / "data/chunk-000/file-000.parquet")
    for f in ref_data:
        assert (
            ours.field(f.name).type == f.type
            if f.name not in ("observation.state", "action")
            else (ours.field(f.name).type.value_type == f.type.value_type)
        )
    assert b"huggingface" in ours.metadata
    ref_ep = pq.read_schema(sample / "meta/episodes/chunk-000/file-000.parquet")
    our_ep = pq.read_schema(root / "meta/episodes/chunk-000/file-000.parquet")
    for f in ref_ep:
        assert f.name in our_ep.names, f.name
        assert our_ep.field(f.name).type == f.type, f.name
    for extra in ("embodiment", "source", "instruction", "original_file"):
        assert extra in our_ep.names
    ref_t, our_t = pq.read_table(sample / "meta/tasks.parquet"), pq.read_table(root / "meta/tasks.parquet")
    assert our_t.schema.equals(ref_t.schema, check_metadata=False)
    assert json.loads(our_t.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    assert our_t.to_pydict() == {"task_index": [0, 1], "task": ["pick", "place"]}


def test_stats_json_format(written, sample):
    root, eps = written
    ours = json.loads((root / "meta/stats.json").read_text())
    ref = json.loads((sample / "meta/stats.json").read_text())
    for feat in ref:
        assert feat in ours, feat
        assert set(ours[feat]) == set(ref[feat]), feat
        assert np.shape(ours[feat]["mean"]) == np.shape(ref[feat]["mean"]) or feat in (
            "observation.state",
            "action",
        )
    assert np.shape(ours[HEAD_IMAGE]["mean"]) == (3, 1, 1)
    assert ours["observation.state"]["count"] == [15]
    # masked stats: the g1 episode's fingertip slots are excluded
    allstate = np.concatenate([e.state for e in eps])
    allmask = np.concatenate([e.state_mask for e in eps])
    d = 30
    np.testing.assert_allclose(
        ours["observation.state"]["mean"][d], allstate[allmask[:, d], d].mean(), rtol=1e-5
    )
    emb = json.loads((root / "meta/embodiment_stats.json").read_text())
    assert set(emb["embodiments"]) == {"human", "g1_inspire"}
    g1 = emb["embodiments"]["g1_inspire"]["observation.state"]
    assert g1["count"][d] == 0 and g1["count"][0] == 4
    hs = np.concatenate([eps[0].state, eps[2].state])
    np.testing.assert_allclose(
        emb["embodiments"]["human"]["action"]["mean"][0],
        np.concatenate([eps[0].action, eps[2].action])[:, 0].mean(),
        rtol=1e-5,
    )
    assert emb["embodiments"]["human"]["observation.state"]["q50"][5] == pytest.approx(
        np.median(hs[:, 5]), abs=0.01
    )


def test_reader_round_trip(written):
    root, eps = written
    ds = LeRobotDataset(root)
    assert ds.num_episodes == 3 and ds.tasks == ["pick", "place"]
    table = ds.episodes()
    assert [e["embodiment"] for e in table] == ["human", "g1_inspire", "human"]
    assert [e["dataset_from_index"] for e in table] == [0, 6, 10]
    for k, e in enumerate(eps):
        fr = ds.frames(k)
        np.testing.assert_array_equal(fr["observation.state"], e.state)
        np.testing.assert_array_equal(fr["action_mask"], e.action_mask)
        np.testing.assert_array_equal(np.isnan(fr["observation.keypoints_2d"]), np.isnan(e.keypoints_2d))
        assert (fr["episode_index"] == k).all()
        img = ds.video_frames(k, [len(e) - 1, 0])
        assert img.shape == (2, 240, 320, 3)
        # random noise images compress badly; still the decoded frame is closest to its own source
        errs = [np.abs(img[0].astype(int) - e.images[HEAD_IMAGE][j]).mean() for j in range(len(e))]
        assert int(np.argmin(errs)) == len(e) - 1


def test_bad_episode_is_refused_and_nothing_written(tmp_path):
    bad = episode(4, "pick")
    bad.action[2, 9] = np.nan
    w = LeRobotWriter(tmp_path / "ds")
    with pytest.raises(DatasetError, match=r"action: non-finite value in a valid slot \(frame 2, dim 9\)"):
        w.add_episode(bad)
    short = episode(4, "pick")
    short.keypoints_2d = short.keypoints_2d[:3]
    with pytest.raises(DatasetError, match="observation.keypoints_2d: shape"):
        w.add_episode(short)
    w.close()
    assert not list((tmp_path / "ds").rglob("*.mp4")) and not list((tmp_path / "ds").rglob("*.tmp*"))
    assert LeRobotDataset(tmp_path / "ds").num_episodes == 0


def _one_data_file(root, dst, rows_order: str = "in-order"):
    """A copy of dataset ``root`` whose episodes share one data file (LeRobot's own layout), its
    rows in episode order, with the episodes in reverse order (each one's rows still one run), or
    interleaved across episodes."""
    import shutil

    shutil.copytree(root, dst, ignore=shutil.ignore_patterns(".innon"))
    files = sorted((dst / "data").rglob("*.parquet"))
    rows = pa.concat_tables([pq.read_table(f) for f in files])
    if rows_order == "reversed":
        rows = pa.concat_tables([pq.read_table(f) for f in reversed(files)])
    elif rows_order == "interleaved":
        rows = rows.take(np.random.default_rng(0).permutation(rows.num_rows))
    for f in files:
        f.unlink()
    pq.write_table(rows, dst / "data" / "chunk-000" / "file-000.parquet")
    for f in (dst / "meta" / "episodes").rglob("*.parquet"):
        t = pq.read_table(f)
        i = t.schema.get_field_index("data/file_index")
        zeros = pa.array(np.zeros(t.num_rows, np.int64), t.schema.field(i).type)
        pq.write_table(t.set_column(i, t.schema.field(i), zeros), f)
    return dst


@pytest.mark.parametrize("rows_order", ["in-order", "reversed", "interleaved"])
def test_a_data_file_holding_many_episodes_reads_as_its_episodes(written, tmp_path, rows_order):
    from innon.datasets.framestore import frame_store

    root, eps = written
    shuffle = rows_order == "interleaved"
    merged = LeRobotDataset(_one_data_file(root, tmp_path / "merged", rows_order))
    assert len(list((merged.root / "data").rglob("*.parquet"))) == 1
    for k in (2, 0, 1, 1, 2):  # any order, repeats
        fr = merged.frames(k, columns=["observation.state", "action_mask", "frame_index"])
        # rows keep the file's order (interleaved: episode k's frames, in the file's order)
        order = np.argsort(fr["frame_index"])
        assert shuffle or (order == np.arange(len(eps[k]))).all()
        np.testing.assert_array_equal(fr["frame_index"][order], np.arange(len(eps[k])))
        np.testing.assert_array_equal(fr["observation.state"][order], eps[k].state)
        np.testing.assert_array_equal(fr["action_mask"][order], eps[k].action_mask)
    if not shuffle:  # the frame cache built from the shared file is the per-file one (any episode order)
        a = frame_store(LeRobotDataset(root), override=tmp_path / "c1")
        b = frame_store(merged, override=tmp_path / "c2")
        assert a.read(0, a.rows).tobytes() == b.read(0, b.rows).tobytes()
    else:  # an episode's frames in file order would be out of order: the cache refuses them
        with pytest.raises(DatasetError, match=r"episode \d: episode_index: .*rows are not consecutive"):
            frame_store(merged, override=tmp_path / "c2")


def test_a_shared_data_file_missing_rows_of_one_episode_names_it_and_writes_no_cache(written, tmp_path):
    from innon.datasets.framestore import frame_store

    root, eps = written
    merged = _one_data_file(root, tmp_path / "merged")
    data = next((merged / "data").rglob("*.parquet"))
    t = pq.read_table(data)
    last_of_1 = int(np.flatnonzero(np.asarray(t.column("episode_index")) == 1)[-1])
    pq.write_table(pa.concat_tables([t.slice(0, last_of_1), t.slice(last_of_1 + 1)]), data)
    with pytest.raises(
        DatasetError, match=r"episode 1: length: .*file-000.parquet: 3 rows, episode length 4"
    ):
        frame_store(LeRobotDataset(merged), override=tmp_path / "cache")
    assert not [p for p in (tmp_path / "cache").rglob("*") if p.is_file() and "lock" not in p.name]
