"""A policy server for an official robot turns its action chunk into joints that reach it exactly."""

from __future__ import annotations

import numpy as np

from innon.space import SIDES, layout, relative_angle, rot6d_to_matrix

ROBOT = "g1_inspire"


def _checkpoint_around_the_robot(directory, robot):
    """A tiny random Human0 whose statistics centre the robot's actions on a reachable posture.

    The random model's outputs then unnormalise to wrist targets within a few centimetres of the
    nominal posture's (reachable by G1), so the joint chunk must reproduce them through FK."""
    from innon.datasets.normalize import FeatureStats, Normalizer
    from innon.serve.checkpoint import ACTION_FEATURE, NORMALIZER_FILE, STATE_FEATURE, write_random_checkpoint

    write_random_checkpoint(directory, "tiny", ("human", robot.name))
    # the arms halfway between their limits: every joint can move both ways, so the targets around
    # this posture are reachable (around the nominal one, wrist limits already cut some off)
    q = robot.nominal_q.copy()
    arms = np.r_[robot.groups["left_arm"], robot.groups["right_arm"]]
    q[arms] = 0.5 * (robot.lower[arms] + robot.upper[arms])
    centre = robot.forward(q[None])[0][0]
    half = np.full(layout.DIM, 0.01)

    def stats():
        return FeatureStats(
            tuple(centre), tuple(half), tuple(centre - half), tuple(centre + half), (100,) * layout.DIM
        )

    feats = {e: {STATE_FEATURE: stats(), ACTION_FEATURE: stats()} for e in ("human", robot.name)}
    Normalizer(feats, mode="quantile").save(directory / NORMALIZER_FILE)
    return directory


def test_served_g1_joint_chunk_reproduces_the_action_chunk(tmp_path, robots_dir):
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    from innon.robots import load_robot
    from innon.serve import ServerConfig, load_policy, serve_in_thread

    robot = load_robot(ROBOT, assets=robots_dir, allow_download=False)
    ck = _checkpoint_around_the_robot(tmp_path / "ck", robot)
    policy = load_policy(ck, seed=0, embodiments=(ROBOT,), assets=robots_dir)
    q = robot.nominal_q.copy()
    obs = {
        "observation/images/head": np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8),
        "observation/joint_positions": q,
        "embodiment": ROBOT,
        "prompt": "pick up the cup",
    }
    with serve_in_thread(policy, ServerConfig(port=0)) as server:
        reply = WebsocketClientPolicy("127.0.0.1", server.port).infer(obs)
    actions = np.asarray(reply["actions"], np.float64)
    joints = np.asarray(reply["joint_actions"], np.float64)
    assert joints.shape == (actions.shape[0], robot.nq)
    # the chunk moves (else the check below would be trivial) ...
    for s in SIDES:
        assert np.ptp(actions[:, layout.WRIST_POSITION[s]], axis=0).max() > 5e-3
    # ... and FK of the served joints puts the wrists where the actions ask, to 2 mm / 1 deg: the
    # exact inverse, not the human->robot mapping (which would shrink them by arm_scale toward the head)
    hc, _ = robot.forward(joints)
    for s in SIDES:
        pos = np.linalg.norm(hc[:, layout.WRIST_POSITION[s]] - actions[:, layout.WRIST_POSITION[s]], axis=-1)
        rot = relative_angle(
            rot6d_to_matrix(hc[:, layout.WRIST_ROTATION[s]]),
            rot6d_to_matrix(actions[:, layout.WRIST_ROTATION[s]]),
        )
        print(f"{s}: wrist error max {1e3 * pos.max():.3f} mm, {np.degrees(rot.max()):.3f} deg")
        assert pos.max() <= 2e-3 and np.degrees(rot.max()) <= 1.0
