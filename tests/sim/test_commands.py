from __future__ import annotations

import numpy as np
import pytest

from innon.cli import main
from innon.sim.render import read_mp4
from innon.sim.retarget import RetargetInputError, load_source, load_trajectories


def test_example_npz_and_source_errors(tmp_path):
    out = tmp_path / "ex.npz"
    assert main(["sim", "example", str(out), "--frames", "12"]) == 0
    state, mask = load_source(out)
    assert state.shape == mask.shape == (12, 59) and mask.all()
    ref, _ = load_source("example", frames=12)
    assert np.allclose(state, ref, atol=1e-6)
    bad = tmp_path / "bad.npz"
    np.savez(bad, state=np.zeros((4, 58)), mask=np.ones((4, 58), bool))
    with pytest.raises(RetargetInputError, match=r"bad\.npz.*'state'.*\(T, 59\)"):
        load_source(bad)
    np.savez(bad, state=np.zeros((4, 59)))
    with pytest.raises(RetargetInputError, match="'mask' missing"):
        load_source(bad)
    with pytest.raises(RetargetInputError, match="not found"):
        load_source(tmp_path / "nope.npz")


def test_retarget_command_end_to_end_writes_a_valid_mp4(tmp_path, builtin_robot):
    pytest.importorskip("innon.robots", reason="innon.robots provides the robots' inverse kinematics")
    video, traj = tmp_path / "out.mp4", tmp_path / "q.npz"
    argv = ["retarget", "example", "--robots", "innon_humanoid", "--render", str(video), "--out", str(traj)]
    argv += ["--frames", "3", "--width", "96", "--height", "64"]
    assert main(argv) == 0
    frames = read_mp4(video)
    assert frames.shape == (3, 64, 96, 3)
    assert frames.reshape(-1, 3).std(0).max() > 10
    ((q, names),) = load_trajectories(traj).values()
    assert q.shape == (3, len(names)) and np.isfinite(q).all()
    # the saved trajectories render again with `innon sim render`
    again = tmp_path / "again.mp4"
    assert main(["sim", "render", str(traj), "--render", str(again), "--width", "96", "--height", "64"]) == 0
    assert read_mp4(again).shape == (3, 64, 96, 3)


def test_retarget_command_reports_a_bad_source(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, state=np.zeros((4, 10)), mask=np.ones((4, 10), bool))
    assert main(["retarget", str(bad), "--robots", "innon_humanoid"]) == 2
    assert "bad.npz" in capsys.readouterr().err


def test_source_from_a_unified_dataset_episode(tmp_path):
    lerobot = pytest.importorskip("innon.datasets.lerobot")
    state, mask = load_source("example", frames=6)
    from innon.space.layout import HEAD_POSITION

    eps = []
    for k in range(2):
        s = state.copy()
        s[:, HEAD_POSITION] += k  # two distinguishable episodes
        eps.append(
            lerobot.EpisodeData(
                state=s.astype(np.float32),
                state_mask=mask,
                action=np.concatenate([s[1:], s[-1:]]).astype(np.float32),
                action_mask=mask,
                keypoints_2d=np.full((6, 24), np.nan, np.float32),
                timestamps=np.arange(6) / 30.0,
                images={lerobot.HEAD_IMAGE: np.zeros((6, 240, 320, 3), np.uint8)},
                task="reach",
            )
        )
    with lerobot.LeRobotWriter(tmp_path / "ds", robot_type="human") as w:
        for ep in eps:
            w.add_episode(ep)
    got, got_mask = load_source(tmp_path / "ds", episode=1)
    assert np.allclose(got, eps[1].state, atol=1e-6) and (got_mask == mask).all()
    assert not np.allclose(got, state, atol=1e-3)
    with pytest.raises(RetargetInputError, match="episode 5 out of range"):
        load_source(tmp_path / "ds", episode=5)


def test_retarget_command_on_an_official_robot(tmp_path, robots_dir):
    pytest.importorskip("innon.robots")
    if not (robots_dir / "fourier_gr1t1").is_dir():
        pytest.skip("GR1-T1 description not found")
    video = tmp_path / "gr1.mp4"
    argv = ["retarget", "example", "--robots", "gr1t1_fourier", "--assets", str(robots_dir)]
    argv += ["--render", str(video), "--frames", "2", "--width", "64", "--height", "48", "--no-shadows"]
    assert main(argv) == 0
    assert read_mp4(video).shape == (2, 48, 64, 3)
