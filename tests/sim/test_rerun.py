"""`innon retarget --rerun --save`: the human sequence and each robot's posture in one 3D scene."""

from __future__ import annotations

import numpy as np
import pytest

from innon.cli import main
from innon.sim.retarget import load_source, load_trajectories

pytest.importorskip("rerun", reason="the viewer needs the optional rerun-sdk (pip install 'innon[viz]')")
pytest.importorskip("innon.robots", reason="innon.robots provides the robots' inverse kinematics")
viewer = pytest.importorskip("innon.datasets.viewer")

ROBOTS = ("innon_humanoid", "innon_humanoid_gripper")  # built in: no external files
T = 6


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("retarget_rrd")
    argv = [
        "retarget",
        "example",
        "--robots",
        ",".join(ROBOTS),
        "--frames",
        str(T),
        "--out",
        str(d / "q.npz"),
    ]
    assert main([*argv, "--rerun", "--save", str(d / "scene.rrd")]) == 0
    return viewer.read_rrd(d / "scene.rrd"), load_trajectories(d / "q.npz")


def _translations(tables, entity):
    return np.asarray([v[0] for v in viewer.column(tables[entity], "Transform3D:translation")])


def test_human_and_every_robot_in_one_scene(recording):
    t, trajs = recording
    state, mask = load_source("example", frames=T)
    sk = viewer.Skeleton.from_state(state, mask)
    np.testing.assert_allclose(_translations(t, "/world/human/head"), sk.head[:, :3, 3], atol=1e-5)
    assert [len(p) for p in viewer.column(t["/world/human/fingertips"], "Points3D:positions")] == [10] * T
    heads = []
    for name in ROBOTS:
        q, names = trajs[name]
        for j in names:
            e = f"/world/robots/{name}/model/joints/{j}"
            assert len(viewer.column_frames(t[e], "Transform3D:quaternion")) == T, e
        assert f"/world/robots/{name}/skeleton/left_wrist" in t
        assert f"/joints/{name}/{names[0]}" in t  # the joint trajectories as series
        heads.append(_translations(t, f"/world/robots/{name}/skeleton/head")[0])
    # side by side along -y, each robot's head level with the human's at the first frame
    for i, h in enumerate(heads):
        np.testing.assert_allclose(h, sk.head[0, :3, 3] - [0, (i + 1) * 0.9, 0], atol=1e-6)


def test_robot_model_is_posed_by_the_retargeted_joints(recording):
    """The description's links, composed from the recording's joint transforms, sit on the robot's
    own forward-kinematics skeleton logged beside them: both come from the same q."""
    from innon.robots import load_robot

    t, trajs = recording
    for name in ROBOTS:
        r = load_robot(name)
        wrist = _translations(t, f"/world/robots/{name}/skeleton/right_wrist")
        for k in (0, T - 1):
            P = viewer.compose_frame(
                t, f"{name}/{r.config.hands['right'].wrist_link}", k, root=f"tf#/world/robots/{name}"
            )
            np.testing.assert_allclose(P[:3, 3], wrist[k], atol=1e-5)
        # the arm moved over the sequence: the check above is not of a robot standing still
        assert np.abs(np.diff(wrist, axis=0)).max() > 1e-4


def test_save_without_rerun_is_refused(tmp_path, capsys):
    assert (
        main(
            ["retarget", "example", "--robots", ROBOTS[0], "--frames", "2", "--save", str(tmp_path / "x.rrd")]
        )
        == 2
    )
    assert "--rerun" in capsys.readouterr().err
