"""Robot sources through forward kinematics: Fourier ActionNet (GR1-T1) and PH2D's H1 joint logs."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from innon.datasets.convert import ConvertOptions, convert_dataset
from innon.datasets.lerobot import LeRobotDataset
from tests.datasets.convert_fixtures import (
    frame_level,
    robot_truth,
    smooth_q,
    write_actionnet,
    write_ph2d_processed,
)
from tests.datasets.test_convert_egodex import check_state

N = 10


@pytest.fixture(scope="module")
def gr1(robots_dir):
    from innon.robots import load_robot

    return load_robot("gr1t1_fourier", robots_dir, allow_download=False)


@pytest.fixture(scope="module")
def h1(robots_dir):
    from innon.robots import load_robot

    return load_robot("h1_inspire", robots_dir, allow_download=False)


def test_actionnet_state_and_action_from_fk(tmp_path, gr1, robots_dir):
    src = tmp_path / "src"
    write_actionnet(src, gr1, "ep_000", n=N, seed=0)
    write_actionnet(src, gr1, "ep_001", n=N, seed=1, prompt="wipe the table")
    with h5py.File(src / "ep_001.hdf5", "a") as f:  # NaN in a joint log: skipped, named
        f["state/robot"][3, 20] = np.nan
    opts = ConvertOptions(robot_assets=str(robots_dir))
    s = convert_dataset("actionnet", src, tmp_path / "out", opts=opts, progress=False)
    assert s["converted"] == 1 and s["skipped"][0]["key"] == "ep_001.hdf5"
    assert "NaN" in s["skipped"][0]["reason"]
    ds = LeRobotDataset(tmp_path / "out")
    fr = ds.frames(0)
    with h5py.File(src / "ep_000.hdf5") as f:
        vs = [f["state/robot"][()], f["state/hand"][()]]
        va = [f["action/robot"][()], f["action/hand"][()]]
    want_s, want_a = robot_truth(gr1, ("actionnet_robot", "actionnet_hand"), vs, va)
    assert fr["observation.state"].shape == (N, 59)
    check_state(fr["observation.state"], want_s)
    check_state(fr["action"], want_a)
    ep = ds.episodes()[0]
    assert ep["instruction"] == "hand over the box" and ep["embodiment"] == "gr1t1_fourier"
    img = ds.video_frames(0)
    assert img.shape == (N, 240, 320, 3)
    assert np.abs(img.mean(axis=(1, 2, 3)) - (np.array([frame_level(k) for k in range(N)]) + 5)).max() < 4
    assert ds.info["robot_type"] == "gr1t1_fourier"


def test_ph2d_h1_joint_logs(tmp_path, h1, robots_dir):
    q = smooth_q(h1, N + 1, 3)
    x = h1.q_to_vector("ph2d", q)
    write_ph2d_processed(
        tmp_path / "src" / "processed_episode_0.hdf5", n=N, embodiment="h1_inspire", q=(x[:-1], x[1:])
    )
    opts = ConvertOptions(robot_assets=str(robots_dir))
    s = convert_dataset("ph2d", tmp_path / "src", tmp_path / "out", opts=opts, progress=False)
    assert s["converted"] == 1, s
    fr = LeRobotDataset(tmp_path / "out").frames(0)
    want_s, want_a = robot_truth(h1, ("ph2d",), [x[:-1]], [x[1:]])
    check_state(fr["observation.state"], want_s)
    check_state(fr["action"], want_a)
    assert fr["observation.state_mask"].all()
    assert LeRobotDataset(tmp_path / "out").episodes()[0]["embodiment"] == "h1_inspire"
