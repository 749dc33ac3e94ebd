"""The `innon convert ...`, `innon dataset info` and `innon dataset view` commands, end to end."""

from __future__ import annotations

import json

import numpy as np

from innon.cli import main
from innon.datasets.lerobot import LeRobotDataset
from innon.datasets.video import read_all
from innon.datasets.viz import draw_keypoints
from tests.datasets.convert_fixtures import write_egodex


def test_convert_info_view(tmp_path, capsys):
    write_egodex(tmp_path / "src" / "part1" / "t", "0", n=10)
    write_egodex(tmp_path / "src" / "part1" / "t", "1", n=10, seed=3, drop_key="leftHand")
    out = tmp_path / "out"
    assert main(["convert", "egodex", str(tmp_path / "src"), str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "1 of 2 episodes converted" in text and "missing key 'transforms/leftHand'" in text
    assert main(["dataset", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 1 and info["frames"] == 9 and info["embodiments"]["human"]["episodes"] == 1
    assert info["skipped"][0]["episode"] == "part1/t/1.hdf5"
    clip = tmp_path / "clip.mp4"
    assert main(["dataset", "view", str(out), "--episode", "0", "--out", str(clip)]) == 0
    frames = read_all(clip)
    assert frames.shape == (9, 240, 320, 3)
    # The drawn clip differs from the plain video exactly around the visible keypoints.
    plain = LeRobotDataset(out).video_frames(0)
    assert np.abs(frames.astype(int) - plain).max() > 60


def test_draw_keypoints_marks_pixels():
    frames = np.zeros((2, 240, 320, 3), np.uint8)
    kp = np.full((2, 24), np.nan)
    kp[0, 0:2] = [100, 50]  # left wrist at u=100, v=50 in frame 0
    out = draw_keypoints(frames, kp)
    assert (out[0, 50, 100] > 0).any() and not out[1].any()
    assert not out[0, 200, 300].any()
