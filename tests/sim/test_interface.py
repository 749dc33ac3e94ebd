from __future__ import annotations

import numpy as np
import pytest

from innon.sim.interface import MujocoRobot, MujocoRobotConfig, RobotInterface


@pytest.fixture(scope="module")
def sim(builtin_robot):
    r = MujocoRobot(builtin_robot)
    yield r
    r.close()


def test_is_a_robot_interface(sim):
    assert isinstance(sim, RobotInterface)
    assert sim.control_rate == 30.0
    assert sim.model.opt.timestep == pytest.approx(1 / 30 / sim.cfg.physics_substeps)
    assert sim.read_joint_positions().shape == (sim.nq,) == sim.read_joint_velocities().shape


def test_tracks_a_joint_target_and_never_reports_nan(sim):
    sim.reset()
    q0 = sim.read_joint_positions()
    rng = np.random.default_rng(0)
    target = np.clip(q0 + rng.uniform(-0.4, 0.4, sim.nq), sim.lower, sim.upper)
    sim.send_joint_targets(target)
    t0 = sim.time
    for _ in range(45):  # 1.5 s at 30 Hz
        t = sim.step()
        q, dq = sim.read_joint_positions(), sim.read_joint_velocities()
        assert np.isfinite(q).all() and np.isfinite(dq).all()
    assert t - t0 == pytest.approx(1.5, abs=1e-6)
    act = [sim.joint_names.index(j) for j in sim.actuated]
    err = np.abs(sim.read_joint_positions() - target)[act]
    assert err.max() < 0.02, (sim.joint_names[act[int(err.argmax())]], err.max())
    assert np.abs(sim.read_joint_velocities()).max() < 0.5


def test_bad_targets_are_clipped_or_ignored(sim):
    sim.reset()
    before = sim.target
    wild = np.full(sim.nq, 100.0)
    wild[0] = np.nan
    sim.send_joint_targets(wild)
    tgt = sim.target
    assert np.isfinite(tgt).all() and tgt[0] == before[0]
    assert np.all(tgt <= sim.upper + 1e-12)
    for _ in range(10):
        sim.step()
    q = sim.read_joint_positions()
    assert np.isfinite(q).all()
    with pytest.raises(ValueError, match="shape"):
        sim.send_joint_targets(np.zeros(sim.nq + 1))
    sim.reset(before)


def test_head_camera_image_sees_the_table_and_the_arm_moves_in_it(sim):
    sim.reset()
    img0 = sim.get_images()["head"]
    assert img0.shape == (240, 320, 3) and img0.dtype == np.uint8
    assert img0.reshape(-1, 3).std(0).max() > 10
    # the table's wood colour covers a good part of the lower image
    table = np.asarray(sim.cfg.tabletop.table_rgba[:3]) * 255
    close = (np.abs(img0.astype(float) - table).max(-1) < 45).mean()
    assert close > 0.05, close
    # move an arm forward: the image changes
    q = sim.read_joint_positions()
    k = sim.joint_names.index(next(j for j in sim.joint_names if "shoulder_pitch" in j))
    q2 = q.copy()
    q2[k] = np.clip(q[k] - 1.2, sim.lower[k], sim.upper[k])
    sim.reset(q2)
    img1 = sim.get_images()["head"]
    assert (np.abs(img1.astype(int) - img0.astype(int)).max(-1) > 30).mean() > 0.005
    sim.reset(q)


def test_head_pose_is_the_head_frame_convention(sim):
    T = sim.head_pose()
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert R[2, 0] < -0.2  # the head camera looks down at the table (x forward pitched down)
    assert abs(R[2, 1]) < 1e-6  # no roll: y (left) stays horizontal


def test_config_without_tabletop_and_explicit_head(gr1_source):
    r = MujocoRobot(gr1_source, MujocoRobotConfig(tabletop=None, head_link="head_pitch_link"))
    try:
        r.step()
        assert np.isfinite(r.read_joint_positions()).all()
        with pytest.raises(ValueError, match="head link"):
            MujocoRobot(gr1_source, MujocoRobotConfig(tabletop=None, head_link="nope"))
    finally:
        r.close()


def test_play_replays_a_trajectory_kinematically(sim):
    sim.reset()
    q0 = sim.read_joint_positions()
    k = sim.joint_names.index(next(j for j in sim.joint_names if "shoulder_pitch" in j))
    q = np.stack([q0, q0])
    q[1, k] = np.clip(q0[k] - 1.2, sim.lower[k], sim.upper[k])
    images, heads = sim.play(q)
    assert images.shape == (2, 240, 320, 3) and heads.shape == (2, 4, 4)
    assert (np.abs(images[1].astype(int) - images[0].astype(int)).max(-1) > 30).mean() > 0.005
    assert np.allclose(heads[0], sim.head_pose())  # the arm does not move the head
    assert np.allclose(sim.read_joint_positions(), q0)  # state restored


def test_head_camera_matches_the_robots_head_frame(sim, builtin_robot):
    # the wrists that forward kinematics puts in the head frame H appear where the camera model
    # projects them: the sim's camera is the space's head frame
    if not hasattr(builtin_robot, "inverse"):
        pytest.skip("needs innon.robots")
    from innon.sim import HEAD_CAMERA
    from innon.sim.retarget import example_source
    from innon.space.layout import WRIST_POSITION

    state, mask = example_source(4)
    q = builtin_robot.inverse(state[:1], mask[:1])
    hc, _ = builtin_robot.forward(q)
    images, heads = sim.play(np.concatenate([q, q]))
    away = q.copy()
    for k, jn in enumerate(sim.joint_names):
        if "shoulder_pitch" in jn:
            away[0, k] = sim.upper[k] if abs(sim.upper[k]) > abs(sim.lower[k]) else sim.lower[k]
    moved, _ = sim.play(away)
    for side in ("left", "right"):
        u, v = HEAD_CAMERA.project(hc[0, WRIST_POSITION[side]])
        assert np.isfinite(u), f"{side} wrist in view"
        a = images[0, int(v) - 2 : int(v) + 3, int(u) - 2 : int(u) + 3].astype(int)
        b = moved[0, int(v) - 2 : int(v) + 3, int(u) - 2 : int(u) + 3].astype(int)
        assert np.abs(a - b).max(-1).mean() > 20, side


def test_gains_per_group_and_override(builtin_robot):
    groups = getattr(getattr(builtin_robot, "config", None), "groups", None)
    if not groups:
        pytest.skip("needs an innon.robots robot (joint groups)")
    hand = groups["left_hand"][0]
    arm = groups["left_arm"][0]
    cfg = MujocoRobotConfig(tabletop=None, gains=((arm, 90.0, 5.0),))
    with MujocoRobot(builtin_robot, cfg) as r:
        prefix = f"{r.name}/"
        assert r.model.actuator(prefix + hand).gainprm[0] == pytest.approx(cfg.hand_kp)
        assert r.model.actuator(prefix + arm).gainprm[0] == pytest.approx(90.0)
        assert r.model.actuator(prefix + arm).biasprm[2] == pytest.approx(-5.0)
