import numpy as np
import pytest

from innon.robots.ik import IKOptions, Retargeter
from innon.space import SIDES, layout, relative_angle, rot6d_to_matrix
from innon.space.example import example_sequence


def errors(r, hc_target, q):
    hc, _ = r.forward(q)
    out = {}
    for s in SIDES:
        out[f"{s}_pos"] = np.linalg.norm(
            hc[:, layout.WRIST_POSITION[s]] - hc_target[:, layout.WRIST_POSITION[s]], axis=-1
        )
        out[f"{s}_rot"] = np.degrees(
            relative_angle(
                rot6d_to_matrix(hc[:, layout.WRIST_ROTATION[s]]),
                rot6d_to_matrix(hc_target[:, layout.WRIST_ROTATION[s]]),
            )
        )
        d = (hc[:, layout.FINGERTIPS[s]] - hc_target[:, layout.FINGERTIPS[s]]).reshape(-1, 5, 3)
        out[f"{s}_tip"] = np.linalg.norm(d, axis=-1).ravel()
    return out


def in_limits(r, q):
    return np.isfinite(q).all() and (q >= r.lower - 1e-12).all() and (q <= r.upper + 1e-12).all()


def test_round_trip_random_configurations(any_robot):
    """random in-limit q -> FK -> the default inverse -> FK: wrist <= 2 mm / 1 deg, tips <= 3 mm (median).

    The default is the exact inverse of `forward` (a robot's own actions): no human scaling."""
    r = any_robot
    q = r.random_q(48, np.random.default_rng(11))
    hc, mask = r.forward(q)
    res = r.retarget(hc, mask)
    np.testing.assert_array_equal(res.q, r.inverse(hc, mask, source="robot"))
    assert in_limits(r, res.q)
    e = errors(r, hc, res.q)
    pos = np.r_[e["left_pos"], e["right_pos"]]
    rot = np.r_[e["left_rot"], e["right_rot"]]
    tip = np.r_[e["left_tip"], e["right_tip"]]
    print(
        f"{r.name}: wrist pos median {1e3 * np.median(pos):.3f} mm p95 {1e3 * np.percentile(pos, 95):.3f} mm; "
        f"rot median {np.median(rot):.4f} deg p95 {np.percentile(rot, 95):.4f} deg; "
        f"tips median {1e3 * np.median(tip):.3f} mm p95 {1e3 * np.percentile(tip, 95):.3f} mm"
    )
    assert np.median(pos) <= 2e-3 and np.median(rot) <= 1.0
    assert np.median(tip) <= 3e-3
    assert res.reached.mean() > 0.8
    # the flags agree with the errors
    np.testing.assert_allclose(res.wrist_position_error[:, 1], e["right_pos"], atol=1e-9)


def test_nan_and_far_targets_stay_finite_in_limits_and_flagged(humanoid):
    r = humanoid
    q = r.random_q(8, np.random.default_rng(0))
    hc, mask = r.forward(q)
    hc = hc.copy()
    hc[0, layout.WRIST_POSITION["left"]] = np.nan  # NaN in a slot marked valid
    hc[1, layout.WRIST_POSITION["right"]] = [10.0, 0.0, 0.0]  # 10 m away
    hc[2, layout.FINGERTIPS["left"]] = 5.0  # impossible fingertips
    hc[3, layout.WRIST_ROTATION["right"]] = 0.0  # undecodable rotation
    hc[4] = np.nan
    res = r.retarget(hc, mask, source="robot")
    assert in_limits(r, res.q)
    assert not res.target_valid[0, 0, 0] and not res.target_valid[3, 1, 0]
    assert not res.reached[1] and not res.wrist_reached[1, 1]
    assert not res.hand_reached[2, 0]
    assert not res.target_valid[4].any()
    # the held posture for missing targets: the nominal (no q_init)
    np.testing.assert_allclose(res.q[4, r.groups["left_arm"]], r.nominal_q[r.groups["left_arm"]])
    # far target: the arm stretches toward it (nearest feasible), within limits
    hc_out, _ = r.forward(res.q[1:2])
    d_before = np.linalg.norm(
        hc[1, layout.WRIST_POSITION["right"]] - r.forward(r.nominal_q[None])[0][0, 18:21]
    )
    assert np.linalg.norm(hc_out[0, 18:21] - hc[1, 18:21]) < d_before


def test_masked_slots_hold_the_initial_posture(humanoid):
    r = humanoid
    q_true = r.random_q(6, np.random.default_rng(2))
    q_init = r.random_q(6, np.random.default_rng(3))
    hc, mask = r.forward(q_true)
    mask = mask.copy()
    mask[:, layout.WRIST["left"]] = False
    mask[:, layout.FINGERTIPS["right"]] = False
    q = r.inverse(hc, mask, q_init=q_init, source="robot", warm_start=False)
    np.testing.assert_allclose(q[:, r.groups["left_arm"]], q_init[:, r.groups["left_arm"]])
    np.testing.assert_allclose(q[:, r.groups["right_hand"]], q_init[:, r.groups["right_hand"]])
    e = errors(r, hc, q)
    assert np.median(e["right_pos"]) < 2e-3


def test_gripper_embodiment(gripper_robot):
    r = gripper_robot
    q = r.random_q(10, np.random.default_rng(1))
    hc, mask = r.forward(q)
    assert not mask[:, layout.FINGERTIPS["left"]].any() and not mask[:, layout.FINGERTIPS["right"]].any()
    g = r.joint_names.index("right_gripper_joint")
    np.testing.assert_allclose(hc[:, layout.GRIPPER["right"]], 2 * q[:, g])  # distance = 2 x opening
    res = r.retarget(hc, mask, source="robot")
    np.testing.assert_allclose(res.q[:, g], q[:, g], atol=1e-12)
    hc2, _ = r.forward(res.q)
    np.testing.assert_allclose(hc2[:, layout.GRIPPER["left"]], hc[:, layout.GRIPPER["left"]], atol=1e-12)
    # human data (tips valid, gripper distance valid): the gripper follows the thumb-index distance, clamped
    hs, hm = example_sequence(20).to_flat()
    res = r.retarget(hs, hm, source="human")
    assert in_limits(r, res.q)
    want = np.clip(hs[:, layout.GRIPPER["right"]] / 2, 0, 0.04)
    np.testing.assert_allclose(res.q[:, g], want, atol=1e-12)


def test_hand_objectives_and_scaling(humanoid):
    r = humanoid
    hs, hm = example_sequence(30).to_flat()
    vec = r.retarget(hs, hm, source="human", objective="vector")
    dex = r.retarget(hs, hm, source="human", objective="dexpilot")
    for res in (vec, dex):
        assert in_limits(r, res.q)
    # both fit the scaled human tips far better than the open hand
    open_err = np.linalg.norm(
        r.forward(r.nominal_q[None])[0][0, layout.FINGERTIPS["right"]].reshape(5, 3)
        - hs[:, layout.FINGERTIPS["right"]].reshape(-1, 5, 3) * r.solver.hand["right"].scale[:, None],
        axis=-1,
    )
    assert np.nanmean(vec.fingertip_error[:, 1]) < 0.5 * open_err.mean()
    # dexpilot trades a little tip accuracy for the thumb-finger pair vectors
    hc_v, _ = r.forward(vec.q)
    hc_d, _ = r.forward(dex.q)
    tgt = hs[:, layout.FINGERTIPS["right"]].reshape(-1, 5, 3) * r.solver.hand["right"].scale[:, None]

    def pair_err(hc):
        t = hc[:, layout.FINGERTIPS["right"]].reshape(-1, 5, 3)
        return np.linalg.norm((t[:, 1:] - t[:, :1]) - (tgt[:, 1:] - tgt[:, :1]), axis=-1).mean()

    assert pair_err(hc_d) <= pair_err(hc_v) + 1e-9
    # source="human" scales the tips, the default (the robot's own vector) does not
    rob = r.retarget(hs, hm)
    assert not np.allclose(rob.q[:, r.groups["right_hand"]], vec.q[:, r.groups["right_hand"]])


def test_sequence_output_is_smooth_and_single_frame_deployment(humanoid):
    r = humanoid
    hs, hm = example_sequence(120).to_flat()
    res = r.retarget(hs, hm, source="human")
    assert in_limits(r, res.q)
    step = np.abs(np.diff(res.q, axis=0)).max()
    assert step < 0.35, step  # no branch flips along a smooth human motion
    # deployment: one frame at a time, warm-started from the previous command
    q_prev = res.q[59]
    one = r.retarget(hs[60:61], hm[60:61], q_init=q_prev, source="human")
    assert one.q.shape == (1, r.nq) and in_limits(r, one.q)
    assert np.abs(one.q[0] - res.q[60]).max() < 0.1


def test_warm_start_speeds_up_nothing_it_breaks(humanoid):
    # the coarse-to-fine warm start and the plain parallel solve reach the same accuracy
    r = humanoid
    rng = np.random.default_rng(7)
    keys = r.random_q(6, rng, margin=0.15)
    t = np.linspace(0, 5, 200)
    q = r.apply_mimic(np.stack([np.interp(t, np.arange(6), keys[:, j]) for j in range(r.nq)], 1))
    hc, mask = r.forward(q)
    a = r.retarget(hc, mask, source="robot", warm_start=True)
    b = Retargeter(r, IKOptions(coarse_stride=1)).solve(hc, mask, source="robot")
    for res in (a, b):
        e = errors(r, hc, res.q)
        assert np.median(e["right_pos"]) < 1e-3 and np.median(e["left_rot"]) < 0.5


def test_bad_inputs_raise_clear_errors(humanoid):
    r = humanoid
    with pytest.raises(ValueError, match=r"hc must be \(T, 59\)"):
        r.inverse(np.zeros((3, 50)))
    with pytest.raises(ValueError, match="q_init"):
        r.inverse(np.zeros((3, 59)), q_init=np.zeros((2, r.nq)))
    with pytest.raises(ValueError, match="objective"):
        r.inverse(np.zeros((1, 59)), objective="magic")


@pytest.fixture(scope="module")
def official(robots_dir):
    from .conftest import OFFICIAL, get_robot

    return [get_robot(n, robots_dir) for n in OFFICIAL]


def test_human_sequence_reaches_every_official_robot_in_the_same_posture(official):
    """source="human": the config's shoulder-to-shoulder workspace puts the built-in human motion
    within every official robot's reach (>= 95 % of frames, both wrists) and points each arm the
    same way (shoulder -> wrist directions agree across robots)."""
    hs, hm = example_sequence(300).to_flat()
    dirs = {}
    for r in official:
        res = r.retarget(hs, hm, source="human")
        frac = res.wrist_reached.all(-1).mean()
        print(f"{r.name}: wrists reached on {100 * frac:.1f} % of frames")
        assert frac >= 0.95, (r.name, frac)
        _, _, wr, _ = r.frames(res.q)
        d = np.stack([wr[:, i, :3, 3] - r.solver.arm[s].origin for i, s in enumerate(SIDES)], 1)
        dirs[r.name] = d / np.linalg.norm(d, axis=-1, keepdims=True)
    names = list(dirs)
    for a in names:
        for b in names:
            ang = np.degrees(np.arccos(np.clip((dirs[a] * dirs[b]).sum(-1), -1, 1)))
            assert np.median(ang) < 10.0, (a, b, np.median(ang))


def test_human_workspace_config_errors():
    import yaml

    from innon.robots.config import CONFIG_DIR, RobotConfigError, config_from_dict

    d = yaml.safe_load((CONFIG_DIR / "innon_humanoid.yaml").read_text())
    d["workspace"] = {"reach": 0.8, "raech": 1}
    with pytest.raises(
        RobotConfigError, match=r"^x\.yaml: field 'workspace': unknown key 'raech' \(did you mean 'reach'\?\)"
    ):
        config_from_dict(d, "x.yaml")
    d["workspace"] = {"human_arm": -1}
    with pytest.raises(RobotConfigError, match=r"field 'workspace.human_arm': must be positive"):
        config_from_dict(d, "x.yaml")
    d["workspace"] = {"reach": 0.8, "rotation": [0.1, 0, 0]}
    assert config_from_dict(d, "x.yaml").workspace.rotation == (0.1, 0.0, 0.0)
