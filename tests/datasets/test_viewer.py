"""`innon dataset view --rerun --save`: the .rrd read back with rerun's own reader holds the episode.

An EgoDex-format file (the converter tests' fixture) is converted with a confidence threshold that
masks some landmarks; the recording must hold every entity with one row per frame, the keypoints
and tips where the dataset has them, and gaps (Clears) exactly where the state is masked. Robot
episodes show the robot posed so that its links sit on the recorded skeleton.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from innon.cli import main
from innon.datasets.convert import ConvertOptions, convert_dataset
from innon.datasets.lerobot import KEYPOINTS, LeRobotDataset
from tests.datasets.convert_fixtures import ground_truth, write_egodex

rr = pytest.importorskip("rerun", reason="the viewer needs the optional rerun-sdk (pip install 'innon[viz]')")
viewer = pytest.importorskip("innon.datasets.viewer")

N = 16
ROBOT = "innon_humanoid"  # built in: no external files


@pytest.fixture(scope="module")
def egodex(tmp_path_factory):
    src = tmp_path_factory.mktemp("egodex_src")
    write_egodex(src / "part1" / "cup", "0", n=N, size=(54, 96))
    out = tmp_path_factory.mktemp("egodex_out") / "ds"
    # confidences are drawn in 0.8..1.0: a 0.9 threshold masks about half the landmarks
    summary = convert_dataset(
        "egodex", src, out, progress=False, opts=ConvertOptions(confidence_threshold=0.9)
    )
    assert summary["converted"] == 1
    return out


@pytest.fixture(scope="module")
def egodex_rrd(egodex, tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "episode.rrd"
    assert main(["dataset", "view", str(egodex), "--episode", "0", "--rerun", "--save", str(path)]) == 0
    return path


def _rows(tables, entity, col):
    return viewer.column(tables[entity], col)


def test_recording_holds_every_entity_with_a_row_per_frame(egodex, egodex_rrd):
    ds = LeRobotDataset(egodex)
    T = ds.episode(0)["length"]
    t = viewer.read_rrd(egodex_rrd)
    per_frame = ["/head/image", "/head/image/keypoints", "/head/image/fingers", "/world/human/head",
                 "/world/human/left_wrist", "/world/human/right_wrist", "/world/human/fingertips",
                 "/world/human/fingers"]  # fmt: skip
    for e in per_frame:
        assert e in t, e
        assert len(viewer.column_frames(t[e], next(c for c in t[e][0].schema.names if ":" in c))) == T, e
    for e in ("/info", "/world"):
        assert e in t and all(b.num_rows == 1 for b in t[e])
    info = _rows(t, "/info", "TextDocument:text")[0][0]
    ep = ds.episode(0)
    assert ep["instruction"] in info and "**embodiment**: human" in info
    # the timeline is the episode's timestamps
    b = t["/head/image"][0]
    ns = np.asarray(b.column("time").cast("int64").to_pylist())
    fr = ds.frames(0)
    np.testing.assert_allclose(
        ns[np.argsort(b.column("frame").to_pylist())] / 1e9, fr["timestamp"], atol=1e-6
    )
    # the head images are the dataset's frames (JPEG)
    from PIL import Image

    blobs = _rows(t, "/head/image", "EncodedImage:blob")
    img = np.asarray(Image.open(io.BytesIO(bytes(blobs[5][0]))))
    assert img.shape == (240, 320, 3)
    assert np.abs(img.astype(float) - ds.video_frames(0, [5])[0]).mean() < 3


def test_state_series_have_gaps_exactly_where_masked(egodex, egodex_rrd):
    fr = LeRobotDataset(egodex).frames(0)
    state, mask = fr["observation.state"], fr["observation.state_mask"]
    assert (~mask).any() and mask.any()  # the threshold masked something: gaps to check
    t = viewer.read_rrd(egodex_rrd)
    entities = viewer.state_entities()
    assert len(entities) == 59 and sorted(d for _, d in entities) == list(range(59))
    gaps = 0
    for path, d in entities:
        tab = t["/" + path]
        np.testing.assert_array_equal(
            viewer.column_frames(tab, "Scalars:scalars"), np.flatnonzero(mask[:, d])
        )
        np.testing.assert_array_equal(
            viewer.column_frames(tab, "Clear:is_recursive"), np.flatnonzero(~mask[:, d])
        )
        vals = np.asarray([v[0] for v in viewer.column(tab, "Scalars:scalars")])
        np.testing.assert_allclose(vals, state[mask[:, d], d], atol=1e-6)
        gaps += int((~mask[:, d]).sum())
    assert gaps == int((~mask).sum())
    from innon.space import layout

    for s in layout.SIDES:
        g = layout.GRIPPER[s]
        tab = t[f"/gripper/{s}"]
        np.testing.assert_array_equal(
            viewer.column_frames(tab, "Scalars:scalars"), np.flatnonzero(mask[:, g])
        )


def test_tips_and_keypoints_where_the_dataset_has_them(egodex, egodex_rrd):
    fr = LeRobotDataset(egodex).frames(0)
    T = len(fr["timestamp"])
    t = viewer.read_rrd(egodex_rrd)
    # 3D tips: the converter's ground truth in the episode world, only where the tips are valid
    _, _, _, _, lm_W = ground_truth(N)
    truth = lm_W[:T, :, 4:9]  # (T, 2, 5, 3): thumb..little tips
    sk = viewer.Skeleton.from_state(fr["observation.state"], fr["observation.state_mask"])
    assert (~sk.tip_valid).any() and sk.tip_valid.any()
    tips = viewer.column(t["/world/human/fingertips"], "Points3D:positions")
    assert [len(p or []) for p in tips] == list(sk.tip_valid.reshape(T, 10).sum(1))
    for k in range(T):
        got = np.asarray(tips[k] or np.zeros((0, 3)))
        np.testing.assert_allclose(got, truth[k][sk.tip_valid[k]], atol=2e-3)
    segs = viewer.column(t["/world/human/fingers"], "LineStrips3D:strips")
    assert [len(s or []) for s in segs] == [len(p or []) for p in tips]
    # the wrist axes vanish (length 0) exactly where a wrist is masked
    for i, side in enumerate(("left", "right")):
        L = np.asarray(
            [v[0] for v in viewer.column(t[f"/world/human/{side}_wrist"], "TransformAxes3D:axis_length")]
        )
        np.testing.assert_array_equal(L > 0, sk.wrist_valid[:, i])
    # 2D keypoints: the stored projections, the finite ones only
    kp = fr[KEYPOINTS].reshape(T, 12, 2)
    ok = np.isfinite(kp).all(-1)
    assert ok.any()
    pts = viewer.column(t["/head/image/keypoints"], "Points2D:positions")
    assert [len(p or []) for p in pts] == list(ok.sum(1))
    for k in range(T):
        np.testing.assert_allclose(np.asarray(pts[k] or np.zeros((0, 2))), kp[k][ok[k]], atol=1e-4)


def _robot_dataset(root, joints: bool):
    """A robot episode of the built-in humanoid, as converters store it (state = FK in the episode
    world); with ``joints`` also the raw joint log `innon run` writes beside its dataset."""
    from innon.datasets.lerobot import HEAD_IMAGE, KEYPOINT_DIM, EpisodeData, LeRobotWriter
    from innon.robots import load_robot

    r = load_robot(ROBOT)
    q = r.smooth_q_path(13, 0.05, seed=3)
    state, mask = r.forward(q, episode_world=True)
    T = len(q) - 1
    ep = EpisodeData(
        state=state[:-1].astype(np.float32), state_mask=mask[:-1], action=state[1:].astype(np.float32),
        action_mask=mask[1:], keypoints_2d=np.full((T, KEYPOINT_DIM), np.nan, np.float32),
        timestamps=np.arange(T) / 30.0, images={HEAD_IMAGE: np.full((T, 240, 320, 3), 80, np.uint8)},
        task="wave", embodiment=r.name, source="test",
    )  # fmt: skip
    with LeRobotWriter(root, fps=30, robot_type=r.name) as w:
        w.add_episode(ep)
    if joints:
        (root / "joints").mkdir()
        np.savez(root / "joints" / "episode_000000.npz", q=q[:-1], joint_names=np.array(r.joint_names))
    return r, q[:-1]


@pytest.mark.parametrize("joints", [False, True])
def test_robot_episode_shows_the_robot_on_its_skeleton(tmp_path, joints, capsys):
    root = tmp_path / "robot_ds"
    robot, q = _robot_dataset(root, joints)
    path = tmp_path / "robot.rrd"
    assert main(["dataset", "view", str(root), "--rerun", "--save", str(path)]) == 0
    printed = capsys.readouterr().out
    assert ("recorded joints" in printed) == joints and ("exact inverse" in printed) != joints
    t = viewer.read_rrd(path)
    T = len(q)
    moving = [j for j in robot.joint_names if f"/world/robot/joints/{j}" in t]
    assert len(moving) == robot.nq  # every joint of q animated, one row per frame
    for j in moving:
        assert len(viewer.column_frames(t[f"/world/robot/joints/{j}"], "Transform3D:quaternion")) == T
    assert any(
        "Boxes3D:half_sizes" in b.schema.names
        for e, bs in t.items()
        if e.startswith("/world/robot/")
        for b in bs
    )
    fr = LeRobotDataset(root).frames(0)
    sk = viewer.Skeleton.from_state(fr["observation.state"], fr["observation.state_mask"])
    # what the viewer composes from the recording: the robot's wrist and tip links on the skeleton
    tol = 2e-5 if joints else 1e-3  # recorded joints: float32 state only; else the IK's tolerance
    for k in (0, T // 2, T - 1):
        for i, s in enumerate(("left", "right")):
            P = viewer.compose_frame(t, f"{ROBOT}/{robot.config.hands[s].wrist_link}", k)
            assert np.linalg.norm(P[:3, 3] - sk.wrists[k, i, :3, 3]) < tol
        tip = robot.config.hands["right"].fingertips["index"]
        P = viewer.compose_frame(t, f"{ROBOT}/{tip.link}", k)
        assert np.linalg.norm(P[:3, :3] @ np.asarray(tip.offset) + P[:3, 3] - sk.tips[k, 1, 1]) < tol


def test_view_without_rerun_flag_refuses_save(egodex, tmp_path, capsys):
    assert main(["dataset", "view", str(egodex), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "--rerun" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


def test_the_viewer_itself_puts_the_robot_on_the_skeleton(tmp_path):
    """A headless Rerun viewer opens the recording: no view reports an error, and the viewer's
    own transform graph places the robot's wrist links on the recorded skeleton."""
    root = tmp_path / "robot_ds"
    robot, q = _robot_dataset(root, joints=False)
    path = tmp_path / "robot.rrd"
    viewer.view_episode(root, 0, save=path)
    fr = LeRobotDataset(root).frames(0)
    sk = viewer.Skeleton.from_state(fr["observation.state"], fr["observation.state_mask"])
    try:
        hv = viewer.HeadlessViewer(path).__enter__()
    except viewer.ViewerError as e:
        pytest.skip(str(e))
    try:
        for k in (2, len(q) - 1):
            hv.at(k, settle_s=0.5)
            for i, s in enumerate(("left", "right")):
                P = hv.pose(f"{ROBOT}/{robot.config.hands[s].wrist_link}")
                assert np.linalg.norm(P[:3, 3] - sk.wrists[k, i, :3, 3]) < 1e-3, (k, s)
        errors = {n: [r.summary for r in rs if r.severity == "error"] for n, rs in hv.reports().items()}
        assert not any(errors.values()), errors
        png = hv.screenshot(tmp_path / "shot.png")
    finally:
        hv.__exit__(None, None, None)
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), np.float64)
    assert img.shape[0] >= 480 and img.std() > 10  # the viewer painted something
