"""Assembly of episode parts: the exact-merge property end to end, the former part format, and the
scale benchmark's code path (benchmarks/assembly.py at its smallest size)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from benchmarks import assembly as bench

from innon.datasets.assembly import PART_FORMAT_V1, finalize, list_parts, part_dir, read_part, write_part
from innon.datasets.lerobot import ACTION, OBS_STATE, LeRobotDataset
from innon.datasets.stats import DEFAULT_GRID, RunningStats, load_stats_state, stats_state


def _episodes(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    embs = ("human", "g1_inspire")
    return [bench.synthetic_episode(k, int(rng.integers(20, 60)), embs[k % 3 == 2], rng) for k in range(n)]


def _bin_width(v):
    lo, hi = DEFAULT_GRID.bin_edges(DEFAULT_GRID.bin_index(np.asarray(v, np.float64)))
    return hi - lo


def test_assembled_statistics_are_those_of_the_concatenation(tmp_path):
    """Per-episode parts (written by workers), assembled in blocks: the per-embodiment histograms
    equal the histograms of the concatenated episodes, and every quantile in embodiment_stats.json
    and stats.json is within one bin of numpy's quantile of the concatenated data."""
    eps = _episodes(40)
    for k, ep in enumerate(eps):
        write_part(tmp_path, k, ep, image_keys=())
    info = finalize(tmp_path, chunks_size=16)  # several episode tables and stats batches
    assert info["total_episodes"] == 40 and info["total_frames"] == sum(len(e) for e in eps)
    doc = json.loads((tmp_path / "meta" / "embodiment_stats.json").read_text())
    state = load_stats_state(doc["state"])
    for emb in ("human", "g1_inspire"):
        mine = [e for e in eps if e.embodiment == emb]
        for feat, attr in ((OBS_STATE, "state"), (ACTION, "action")):
            x = np.concatenate([getattr(e, attr) for e in mine])
            m = np.concatenate([getattr(e, f"{attr}_mask") for e in mine])
            whole = RunningStats(x.shape[1]).update(x, m)
            np.testing.assert_array_equal(state[emb][feat].hist, whole.hist)
            np.testing.assert_array_equal(state[emb][feat].count, whole.count)
            np.testing.assert_allclose(state[emb][feat].mean, whole.mean, rtol=1e-12, atol=1e-15)
            summary = doc["embodiments"][emb][feat]
            for d in np.nonzero(m.any(0))[0]:
                v = x[m[:, d], d].astype(np.float64)
                for q in ("01", "10", "50", "90", "99"):
                    exact = np.quantile(v, int(q) / 100)
                    assert abs(summary[f"q{q}"][d] - exact) <= _bin_width(exact) + 1e-12, (emb, feat, d, q)
    stats = json.loads((tmp_path / "meta" / "stats.json").read_text())
    x = np.concatenate([e.state for e in eps])
    m = np.concatenate([e.state_mask for e in eps])
    for d in (0, 5, 30):
        exact = np.quantile(x[m[:, d], d].astype(np.float64), 0.99)
        assert abs(stats[OBS_STATE]["q99"][d] - exact) <= _bin_width(exact) + 1e-12
    ds = LeRobotDataset(tmp_path)
    assert ds.num_episodes == 40 and [e["dataset_from_index"] for e in ds.episodes()][:2] == [0, len(eps[0])]
    np.testing.assert_array_equal(ds.frames(17)["observation.state"], eps[17].state)


def test_parts_of_the_former_format_assemble_to_the_same_statistics(tmp_path):
    """An output converted by an earlier innon (part.json with JSON histograms) resumes: its parts
    are read and merged exactly like the current ones."""
    eps = _episodes(6, seed=1)
    new, old = tmp_path / "new", tmp_path / "old"
    for k, ep in enumerate(eps):
        write_part(new, k, ep, image_keys=())
        write_part(old, k, ep, image_keys=())
        path = part_dir(old, k) / "part.json"
        meta = json.loads(path.read_text())
        stats = {
            f: RunningStats(59, name=f).update(getattr(ep, a), getattr(ep, f"{a}_mask"))
            for f, a in ((OBS_STATE, "state"), (ACTION, "action"))
        }
        lists = stats_state({"episode": stats})
        for f, rs in stats.items():  # the former sparse-list histogram encoding
            nz_d, nz_b = np.nonzero(rs.hist)
            lists["groups"]["episode"][f]["hist"] = {
                "dim": nz_d.tolist(),
                "bin": nz_b.tolist(),
                "count": rs.hist[nz_d, nz_b].tolist(),
            }

        part = read_part(new, k)
        entries, pos = {}, 0
        for name, shape, d in part.layout:
            entries[name] = {}
            for key in ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"):
                n = 1 if key == "count" else d
                v = part.entries[pos : pos + n]
                entries[name][key] = [int(v[0])] if key == "count" else v.reshape(shape or (d,)).tolist()
                pos += n
        for key in ("entries", "sections", "codec", "size", "packed"):
            del meta[key]
        path.write_text(
            json.dumps({**meta, "format": PART_FORMAT_V1, "lerobot_stats": entries, "stats": lists})
        )
    finalize(new)
    finalize(old)
    for name in ("embodiment_stats.json", "stats.json", "info.json"):
        a = json.loads((new / "meta" / name).read_text())
        b = json.loads((old / "meta" / name).read_text())
        assert a == b, name
    assert list_parts(old) == list(range(6))


def test_assembled_record_stays_compact_over_reassemblies(tmp_path):
    eps = _episodes(5, seed=2)
    for k, ep in enumerate(eps):
        write_part(tmp_path, 2 * k, ep, image_keys=())  # slots 0, 2, ..., 8
    for _ in range(3):
        finalize(tmp_path)
    rec = json.loads((tmp_path / ".innon" / "assembled.json").read_text())
    assert rec["groups"] == [
        {
            "chunks_size": 1000,
            "image_keys": [],
            "slots": [[0, 1], [2, 3], [4, 5], [6, 7], [8, 9]],
            "episode_tables": 1,
        }
    ]


@pytest.mark.timeout(600)
def test_the_scale_benchmark_runs_at_its_smallest_size(tmp_path, capsys):
    """benchmarks/assembly.py at 10k episodes (metadata only; the data files at 300 episodes):
    the targets that do not depend on the machine's load hold (memory, statistics sizes)."""
    rows = bench.main(
        ["--sizes", "300,10000", "--pool", "200", "--data-files-at", "300", "--root", str(tmp_path)]
    )
    out = capsys.readouterr().out
    assert "10000 episodes" in out and "writing all 300 data files" in out
    big = rows[-1]
    assert big["episodes"] == 10000 and big["frames"] > 10000 * 150
    assert big["peak_rss_mb"] < 1024
    assert set(big["per_embodiment"]) == {"human", "g1_inspire", "gr1_t1"}
    assert all(size < 1e6 for size, _ in big["per_embodiment"].values())
    assert rows[0]["with_data_files"]["episodes"] == 300
