"""PH2D: processed 128-d files (6D rows, Y2Z/hand2inspire frames) and raw recordings -> ground truth."""

from __future__ import annotations

import json

import numpy as np

from innon.datasets.convert import SUMMARY_FILE, convert_dataset
from innon.datasets.lerobot import LeRobotDataset
from innon.space import layout
from tests.datasets.convert_fixtures import (
    frame_level,
    ground_truth,
    write_ph2d_processed,
    write_ph2d_raw_human,
)
from tests.datasets.test_convert_egodex import check_state

N = 10


def test_processed_human_recovers_ground_truth(tmp_path):
    write_ph2d_processed(tmp_path / "src" / "pour" / "processed_episode_0.hdf5", n=N)
    s = convert_dataset("ph2d", tmp_path / "src", tmp_path / "out", progress=False)
    assert s["converted"] == 1, s
    ds = LeRobotDataset(tmp_path / "out")
    fr = ds.frames(0)
    _, vec, _, _, _ = ground_truth(N)
    got_s, got_a = fr["observation.state"], fr["action"]
    # head position is zeroed in PH2D: masked; everything else valid and equal to the ground truth
    m = fr["observation.state_mask"]
    assert not m[:, layout.HEAD_POSITION].any()
    assert m[:, layout.HEAD_ROTATION].all() and m[:, 9:].all()
    # N rows -> N-1 frames: state[t] = the pose at image t (the file's action[t]), action = pose t+1
    want_s, want_a = vec[: N - 1].copy(), vec[1:N].copy()
    want_s[:, layout.HEAD_POSITION] = 0
    want_a[:, layout.HEAD_POSITION] = 0
    got_s[:, layout.HEAD_POSITION] = 0
    got_a[:, layout.HEAD_POSITION] = 0
    check_state(got_s, want_s)
    check_state(got_a, want_a)
    ep = ds.episodes()[0]
    assert ep["instruction"] == "pour water into the bowl" and ep["embodiment"] == "human"
    img = ds.video_frames(0)
    assert img.shape == (N - 1, 240, 320, 3)
    levels = np.array([frame_level(k) for k in range(N - 1)]) + 5
    assert np.abs(img.mean(axis=(1, 2, 3)) - levels).max() < 4
    assert np.isnan(fr["observation.keypoints_2d"]).all()  # no documented ZED intrinsics


def test_raw_human_resampled_from_60hz(tmp_path):
    write_ph2d_raw_human(tmp_path / "src", "rec0", n30=N)
    s = convert_dataset("ph2d", tmp_path / "src", tmp_path / "out", progress=False)
    assert s["converted"] == 1, s
    fr = LeRobotDataset(tmp_path / "out").frames(0)
    _, vec, _, _, _ = ground_truth(N)
    assert fr["observation.state"].shape == (N - 1, 59)
    assert fr["observation.state_mask"].all()
    check_state(fr["observation.state"], vec[:-1])
    check_state(fr["action"], vec[1:])
    img = LeRobotDataset(tmp_path / "out").video_frames(0)
    # left half of the stereo frame, 36x48 -> 240x320
    assert (
        np.abs(img.mean(axis=(1, 2, 3)) - (np.array([frame_level(k) for k in range(N - 1)]) + 2.5)).max() < 4
    )


def test_raw_timestamp_gap_skipped(tmp_path):
    write_ph2d_raw_human(tmp_path / "src", "a_ok", n30=N, seed=1)
    write_ph2d_raw_human(tmp_path / "src", "b_gap", n30=N, seed=2, gap_at=7)
    s = convert_dataset("ph2d", tmp_path / "src", tmp_path / "out", progress=False)
    assert s["converted"] == 1
    report = json.loads((tmp_path / "out" / SUMMARY_FILE).read_text())
    (skip,) = report["skipped"]
    assert skip["episode"] == "b_gap.hdf5" and "timestamp gap" in skip["reason"]
