from __future__ import annotations

import numpy as np
import pytest

from innon.sim import SceneConfig, build_scene, read_mp4, render_trajectories, robot_source, write_mp4


def _two_postures(r) -> np.ndarray:
    lo, hi = r.lower, r.upper
    a = np.clip(np.zeros(len(lo)), lo, hi)
    b = np.clip(np.full(len(lo), 0.7), lo, hi)
    return np.stack([a, b])


@pytest.mark.parametrize("which", ["builtin", "gr1t1"])
def test_rendered_frames_are_nontrivial_and_the_robot_moves(which, request):
    src = request.getfixturevalue("builtin_robot" if which == "builtin" else "gr1_source")
    src = robot_source(src)
    scene = build_scene([src], SceneConfig(offscreen=(160, 120)))
    q = _two_postures(scene.robots[src.name])
    frames = render_trajectories(scene, {src.name: q}, width=160, height=120)
    assert frames.shape == (2, 120, 160, 3) and frames.dtype == np.uint8
    for f in frames:
        assert f.reshape(-1, 3).std(0).max() > 10  # not one colour
    moved = np.abs(frames[0].astype(int) - frames[1].astype(int)).max(-1) > 30
    assert moved.mean() > 0.005, moved.mean()  # a visible part of the image changed
    # the same posture renders the same image (deterministic), so the difference is the motion
    again = render_trajectories(scene, {src.name: q[:1]}, width=160, height=120)
    assert np.abs(again[0].astype(int) - frames[0].astype(int)).max() <= 2


def test_side_by_side_robots_render_into_one_frame(builtin_robot, gr1_source):
    a, b = robot_source(builtin_robot), gr1_source
    scene = build_scene([a, b], SceneConfig(offscreen=(200, 100)))
    qs = {s.name: _two_postures(scene.robots[s.name])[:1] for s in (a, b)}
    f = render_trajectories(scene, qs, width=200, height=100)[0].astype(int)
    bg = f[0, 0]
    left, right = f[:, :100], f[:, 100:]
    # something other than the background on both halves
    assert (np.abs(left - bg).max(-1) > 40).mean() > 0.02
    assert (np.abs(right - bg).max(-1) > 40).mean() > 0.02


def test_mp4_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    frames = np.zeros((5, 48, 63, 3), np.uint8)  # odd width: padded to even for yuv420p
    frames[:, :, :30] = rng.integers(0, 255, 3, dtype=np.uint8)
    frames[np.arange(5), :, np.arange(5) * 10] = 255
    out = write_mp4(tmp_path / "v" / "clip.mp4", frames, fps=30)
    back = read_mp4(out)
    assert back.shape == (5, 48, 64, 3)
    assert np.abs(back[:, :, :63].astype(int) - frames.astype(int)).mean() < 6
    assert not list(out.parent.glob(".clip.*"))  # no temp file left behind
    with pytest.raises(ValueError, match="uint8"):
        write_mp4(tmp_path / "bad.mp4", frames.astype(np.float32))
