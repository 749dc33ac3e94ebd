"""The end-to-end demo at its smallest: MuJoCo data, two trainings, probes, a rendered chunk."""

from __future__ import annotations

import json

import numpy as np

from innon.datasets.lerobot import LeRobotDataset
from innon.demo.data import ROBOT, DemoDataConfig
from innon.demo.pipeline import DemoConfig, run_demo


def test_demo_end_to_end_small(tmp_path):
    cfg = DemoConfig(data=DemoDataConfig(human_episodes=2, robot_episodes=2, frames=8), steps=2, batch_size=4,
                     probe_samples_per_episode=4, progress=False)  # fmt: skip
    s = run_demo(tmp_path, cfg)
    ds = LeRobotDataset(tmp_path / "data")
    assert sorted(e["embodiment"] for e in ds.episodes()) == ["human", "human", ROBOT, ROBOT]
    # robot episodes carry the robot's own FK state: the next state is the action (chunk of 1)
    f = ds.frames(1)
    np.testing.assert_allclose(f["observation.state"][1:], f["action"][:-1], atol=1e-6)
    frames = ds.video_frames(1, [0])
    assert frames.shape == (1, 240, 320, 3) and frames.std() > 10  # a rendered image, not a blank
    with_d, without_d = s["runs"]
    assert with_d["discriminator"] and not without_d["discriminator"] and without_d["disc_acc"] is None
    for r in s["runs"]:
        assert np.isfinite(r["final_loss"]) and 0 <= r["probe_accuracy"] <= 1
        for p in r["probe_pngs"].values():
            assert (tmp_path / p).is_file() or __import__("pathlib").Path(p).is_file()
    c = s["chunk"]
    assert c["chunk_steps"] >= 1 and np.isfinite(c["wrist_position_error_m"])
    npz = np.load(c["png"].replace(".png", "").replace("predicted_chunk_robot", "predicted_chunk") + ".npz")
    assert npz["q"].shape[0] == c["chunk_steps"] and np.isfinite(npz["q"]).all()
    assert "| with discriminator" in s["table"] and "| without discriminator" in s["table"]
    assert json.loads((tmp_path / "summary.json").read_text())["timings"]["total_s"] > 0
