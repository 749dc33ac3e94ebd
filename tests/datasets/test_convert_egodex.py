"""EgoDex: format-faithful files from a ground truth -> converter -> the ground truth back."""

from __future__ import annotations

import numpy as np
import pytest

from innon.datasets.convert import convert_dataset
from innon.datasets.lerobot import HEAD_IMAGE, LeRobotDataset
from innon.datasets.video import crop_box_4x3
from innon.space import layout, rot6d_to_matrix, rotation_angle
from tests.datasets.convert_fixtures import frame_level, ground_truth, write_egodex

N = 12


def rot_err_deg(a: np.ndarray, b: np.ndarray) -> float:
    Ra, Rb = rot6d_to_matrix(a), rot6d_to_matrix(b)
    return float(np.rad2deg(rotation_angle(np.swapaxes(Ra, -1, -2) @ Rb)).max())


def check_state(got: np.ndarray, want: np.ndarray) -> None:
    pos = [layout.HEAD_POSITION, layout.WRIST_POSITION["left"], layout.WRIST_POSITION["right"]]
    pos += [layout.FINGERTIPS[s] for s in layout.SIDES]
    for sl in pos:
        assert np.abs(got[:, sl] - want[:, sl]).max() <= 1e-3
    for sl in [layout.HEAD_ROTATION, layout.WRIST_ROTATION["left"], layout.WRIST_ROTATION["right"]]:
        assert rot_err_deg(got[:, sl], want[:, sl]) <= 0.1


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    src = tmp_path_factory.mktemp("egodex")
    info = write_egodex(src / "part1" / "cup", "0", n=N)
    out = tmp_path_factory.mktemp("out")
    summary = convert_dataset("egodex", src, out, progress=False)
    return src, out, summary, info


def test_ground_truth_recovered(converted):
    _, out, summary, _ = converted
    assert summary["converted"] == 1 and not summary["skipped"]
    ds = LeRobotDataset(out)
    fr = ds.frames(0)
    _, vec, mask, _, _ = ground_truth(N)
    assert fr["observation.state"].shape == (N - 1, 59)
    check_state(fr["observation.state"], vec[:-1])
    # action[t] = state[t+1]
    check_state(fr["action"], vec[1:])
    assert fr["observation.state_mask"].all() and fr["action_mask"].all()
    np.testing.assert_allclose(fr["timestamp"], np.arange(N - 1) / 30.0, atol=1e-6)
    assert ds.fps == 30


def test_language_images_and_metadata(converted):
    _, out, _, _ = converted
    ds = LeRobotDataset(out)
    ep = ds.episodes()[0]
    # reversible + which_llm_description '2' -> the second description
    assert ep["instruction"] == "put down the red cup" == ds.tasks[0]
    assert ep["embodiment"] == "human" and ep["source"] == "egodex"
    assert ep["original_file"] == "part1/cup/0.hdf5"
    img = ds.video_frames(0)
    assert img.shape == (N - 1, 240, 320, 3)
    levels = img.mean(axis=(1, 2, 3))
    want = np.array([frame_level(k) for k in range(N - 1)]) + 5  # + mean of the gradient
    assert np.abs(levels - want).max() < 4
    feat = ds.info["features"][HEAD_IMAGE]
    assert feat["shape"] == [240, 320, 3] and feat["info"]["video.codec"] == "h264"


def test_keypoints_match_projection_in_source_pixels(converted):
    _, out, _, info = converted
    fr = LeRobotDataset(out).frames(0)
    tr = info["tracking"]
    h, w = info["size"]
    K = info["K"]
    cam = info["camera_arkit"]
    from innon.space import ARKIT_TO_ZUP

    # Project the ground-truth landmarks with the ARKit camera (looks along -z, y up) in SOURCE pixels.
    pts = tr.landmarks[:, :, [0, 4, 5, 6, 7, 8]] @ np.linalg.inv(ARKIT_TO_ZUP)[:3, :3].T
    rel = pts - cam[:, None, None, :3, 3]
    x = np.einsum("tji,tskj->tski", cam[:, :3, :3], rel)
    u = K[0, 0] * x[..., 0] / -x[..., 2] + K[0, 2]
    v = K[1, 1] * -x[..., 1] / -x[..., 2] + K[1, 2]
    top, left, ch, cw = crop_box_4x3(h, w)
    s = 320 / cw
    uo, vo = (u + 0.5 - left) * s - 0.5, (v + 0.5 - top) * s - 0.5
    want = np.stack([uo, vo], -1).reshape(N, 24)[: N - 1]
    got = fr["observation.keypoints_2d"]
    vis = np.isfinite(got)
    inside = (want[:, 0::2] >= 0) & (want[:, 0::2] < 320) & (want[:, 1::2] >= 0) & (want[:, 1::2] < 240)
    assert vis.any()
    np.testing.assert_array_equal(vis[:, 0::2], inside)
    np.testing.assert_allclose(got[vis], want[vis], atol=0.05)


def test_language_rule_non_reversible(tmp_path):
    write_egodex(tmp_path / "src" / "t", "0", n=6, which="2", llm_type="other")
    convert_dataset("egodex", tmp_path / "src", tmp_path / "out", progress=False)
    assert LeRobotDataset(tmp_path / "out").episodes()[0]["instruction"] == "pick up the red cup"
