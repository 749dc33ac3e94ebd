"""The runtime drives the built-in embodiment in MuJoCo within its joint and velocity limits."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from openpi_client.websocket_client_policy import WebsocketClientPolicy

from innon.serve import BrokerConfig, Runtime, RuntimeConfig, serve_in_thread

from .conftest import ROBOT

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


@pytest.fixture(scope="module")
def kin():
    from innon.robots import load_robot

    return load_robot(ROBOT)


def make_sim(kin):
    from innon.sim.interface import MujocoRobot

    return MujocoRobot(kin)


class AdversarialPolicy:
    """A policy client whose joint chunks are as bad as they get (an input generator, not a mock)."""

    def __init__(self, kin, seed: int):
        self.kin, self.rng, self.calls = kin, np.random.default_rng(seed), 0

    def infer(self, obs: dict) -> dict:
        n, H, rng, kin = self.kin.nq, 10, self.rng, self.kin
        kind = self.calls % 8
        self.calls += 1
        if kind == 0:
            return {"joint_actions": np.full((H, n), np.nan)}
        if kind == 1:
            return {"joint_actions": rng.normal(size=(H, n)) * 1e6}
        if kind == 2:  # a jump to the opposite limits every step
            return {"joint_actions": np.where(np.arange(H)[:, None] % 2 == 0, kin.upper + 1, kin.lower - 1)}
        if kind == 3:  # a far jump right after the replan, then hold it
            return {"joint_actions": np.where(rng.random((1, n)) < 0.5, kin.upper, kin.lower).repeat(H, 0)}
        if kind == 4:
            chunk = rng.uniform(kin.lower, kin.upper, (H, n))
            chunk[rng.random((H, n)) < 0.3] = np.inf
            return {"joint_actions": chunk}
        if kind == 5:
            return {"joint_actions": np.zeros((H, n + 3))}  # wrong width
        if kind == 6:
            raise RuntimeError("Error in inference server: connection lost")
        return {"actions": np.full((H, 59), 1e9)}  # human-centric only: retargeted on the robot side


def check_limits(kin, rt, rec):
    a = rec.arrays()
    lo, hi = rt.safety.lower, rt.safety.upper
    cmd = a["command"]
    assert np.all(np.isfinite(cmd))
    # commands: within the margined limits, or (joints that started inside the margin) no further out
    q0 = a["q"][0]
    assert np.all(cmd >= np.minimum(lo, q0)) and np.all(cmd <= np.maximum(hi, q0))
    assert np.all(cmd >= kin.lower) and np.all(cmd <= kin.upper)
    vel = np.where(np.isfinite(kin.velocity_limit) & (kin.velocity_limit > 0), kin.velocity_limit, 1.0)
    steps = np.abs(np.diff(np.vstack([a["q"][:1], cmd]), axis=0))
    assert np.all(steps <= rt.config.safety.velocity_scale * vel * rt.dt + 1e-9)
    jumps = steps[a["replanned"]]
    assert np.all(jumps <= rt.config.safety.max_replan_jump + 1e-9)
    # the simulated robot itself: positions within the limits, up to MuJoCo's soft constraints
    # (mimic finger joints follow their source through a soft equality: ~2 mrad at a limit),
    # and measured speeds within the velocity limits
    assert np.all(a["q"] >= kin.lower - 3e-3) and np.all(a["q"] <= kin.upper + 3e-3)
    assert np.all(np.abs(a["dq"]) <= vel), np.max(np.abs(a["dq"]) / vel)


@pytest.mark.parametrize("seed,ensemble", [(0, False), (1, True)])
def test_adversarial_chunks_never_exceed_joint_or_velocity_limits(kin, seed, ensemble):
    logging.disable(logging.WARNING)
    try:
        with make_sim(kin) as sim:
            broker = BrokerConfig(replan_every=3 if ensemble else 5, ensemble=ensemble)
            rt = Runtime(
                sim,
                kin,
                AdversarialPolicy(kin, seed),
                RuntimeConfig(seconds=4.0, broker=broker, image_every=1000),
            )
            rec = rt.run()
    finally:
        logging.disable(logging.NOTSET)
    assert len(rec.q) == 120
    check_limits(kin, rt, rec)
    c = rt.safety.counts
    assert c.nonfinite > 0 and c.velocity_clipped > 0 and c.limit_clipped > 0
    assert any("connection lost" in e for _, e in rec.policy_errors)
    assert any("expected (H" in e for _, e in rec.policy_errors)
    # the robot actually moved (safety does not simply freeze it)
    assert np.abs(rec.arrays()["q"] - rec.arrays()["q"][0]).max() > 0.1


def test_runtime_with_a_real_server_records_a_unified_episode(kin, serve_policy, checkpoint_dir, tmp_path):
    from innon.datasets.lerobot import LeRobotDataset

    with serve_in_thread(serve_policy) as server, make_sim(kin) as sim:
        client = WebsocketClientPolicy("127.0.0.1", server.port)
        cfg = RuntimeConfig(
            seconds=2.0, prompt="wave hello", broker=BrokerConfig(replan_every=10), image_every=30
        )
        rt = Runtime(sim, kin, client, cfg)
        rec = rt.run()
        out = rt.save(tmp_path / "deploy", original_file=str(checkpoint_dir))
    assert len(rec.q) == 60 and not rec.policy_errors and len(rec.latency_ms) == 6
    check_limits(kin, rt, rec)
    ds = LeRobotDataset(out)
    assert ds.num_episodes == 1 and ds.num_frames == 60
    ep = ds.episode(0)
    assert ep["embodiment"] == ROBOT and ep["instruction"] == "wave hello"
    frames = ds.frames(0)
    hc, mask = kin.forward(rec.arrays()["q"], episode_world=True)  # as every dataset episode
    np.testing.assert_allclose(frames["observation.state"], hc, atol=1e-5)
    hc_cmd, _ = kin.forward(rec.arrays()["command"], episode_world=True)
    np.testing.assert_allclose(frames["action"], hc_cmd, atol=1e-5)
    video = ds.video_frames(0, indices=[0, 59])
    assert video.shape == (2, 240, 320, 3) and video.std() > 0  # a rendered scene, not a blank frame
    log = np.load(out / "joints" / "episode_000000.npz")
    np.testing.assert_allclose(log["command"], rec.arrays()["command"])


def test_innon_run_command_in_process(checkpoint_dir, tmp_path, capsys):
    from innon.cli import main

    out = tmp_path / "run"
    argv = ["run", str(checkpoint_dir), "--robot", ROBOT, "--env", "sim", "--seconds", "0.5", "--seed", "0"]
    rc = main([*argv, "--out", str(out), "--image-every", "100", "--prompt", "reach"])
    assert rc in (0, None)
    assert "15 steps" in capsys.readouterr().out
    from innon.datasets.lerobot import LeRobotDataset

    assert LeRobotDataset(out).num_frames == 15


def test_innon_run_command_through_a_server(serve_policy, checkpoint_dir, tmp_path, capsys):
    from innon.cli import main
    from innon.datasets.lerobot import LeRobotDataset

    out = tmp_path / "run"
    with serve_in_thread(serve_policy) as server:
        argv = ["run", str(checkpoint_dir), "--robot", ROBOT, "--server", server.url, "--seconds", "0.5"]
        assert main([*argv, "--out", str(out), "--image-every", "100", "--replan-every", "5"]) == 0
    printed = capsys.readouterr().out
    assert "15 steps" in printed and "3 policy calls" in printed and "0 failed" in printed
    assert LeRobotDataset(out).num_frames == 15
