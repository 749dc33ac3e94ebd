"""On-task recordings: Vision Pro (Vuer frame logs) and Aria (MPS CSVs) -> ground truth."""

from __future__ import annotations

import numpy as np

from innon.datasets.convert import convert_dataset
from innon.datasets.lerobot import LeRobotDataset
from innon.space import layout
from tests.datasets.convert_fixtures import frame_level, ground_truth, write_aria, write_visionpro
from tests.datasets.test_convert_egodex import check_state

N = 10


def test_visionpro_vuer_log(tmp_path):
    info = write_visionpro(tmp_path / "src", "take0", n=N)
    s = convert_dataset("visionpro", tmp_path / "src", tmp_path / "out", progress=False)
    assert s["converted"] == 1, s
    ds = LeRobotDataset(tmp_path / "out")
    fr = ds.frames(0)
    _, vec, _, head_W, lm_W = ground_truth(N)
    check_state(fr["observation.state"], vec[:-1])
    check_state(fr["action"], vec[1:])
    assert fr["observation.state_mask"].all()
    ep = ds.episodes()[0]
    assert ep["instruction"] == "stack the blocks" and ep["source"] == "visionpro"
    # keypoints: the head camera (x forward in H) with the given intrinsics, 60x80 -> 240x320 (x4)
    K = info["K"]
    p = np.einsum(
        "tji,tskj->tski", head_W[:, :3, :3], lm_W[:, :, [0, 4, 5, 6, 7, 8]] - head_W[:, None, None, :3, 3]
    )
    x, y, z = -p[..., 1], -p[..., 2], p[..., 0]  # OpenCV axes from the head frame
    u = ((K[0, 0] * x / z + K[0, 2]) + 0.5) * 4 - 0.5
    v = ((K[1, 1] * y / z + K[1, 2]) + 0.5) * 4 - 0.5
    want = np.stack([u, v], -1).reshape(N, 24)[:-1]
    got = fr["observation.keypoints_2d"]
    vis = np.isfinite(got)
    assert vis.any()
    np.testing.assert_allclose(got[vis], want[vis], atol=0.05)
    img = ds.video_frames(0)
    assert img.shape == (N - 1, 240, 320, 3)


def test_aria_mps(tmp_path):
    write_aria(tmp_path / "src" / "rec1", n=N, drop_left_at=4)
    s = convert_dataset("aria", tmp_path / "src", tmp_path / "out", progress=False)
    assert s["converted"] == 1, s
    ds = LeRobotDataset(tmp_path / "out")
    fr = ds.frames(0)
    _, vec, _, _, _ = ground_truth(N)
    m = fr["observation.state_mask"]
    # The left hand is absent (confidence -1) at hand sample 4: its slots are masked there (and at a
    # neighbouring frame whose interpolation would use that sample); everything else stays valid.
    left = np.r_[np.arange(59)[layout.WRIST["left"]], np.arange(59)[layout.FINGERTIPS["left"]]]
    assert not m[4, left].any()
    bad = ~m[:, left].all(-1)
    assert set(np.flatnonzero(bad)) <= {3, 4, 5}
    others = np.setdiff1d(np.arange(59), np.r_[left, layout.GRIPPER["left"]])
    assert m[:, others].all()
    keep = ~bad
    check_state(fr["observation.state"][keep], vec[:-1][keep])
    assert ds.episodes()[0]["instruction"] == "open the drawer"
    img = ds.video_frames(0)
    assert np.abs(img.mean(axis=(1, 2, 3)) - (np.array([frame_level(k) for k in range(N - 1)]) + 5)).max() < 4
