"""load_policy reads save_pretrained directories and the trainer's own checkpoints."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from innon.serve import CheckpointError, load_policy, parse_request

from .conftest import ROBOT


def test_training_run_directory_resolves_to_the_newest_checkpoint_with_ema_weights(checkpoint_dir, tmp_path):
    from innon.datasets.normalize import Normalizer
    from innon.model import Human0
    from innon.train.checkpoint import write_checkpoint

    model = Human0.from_pretrained(checkpoint_dir)
    state = {k: v.clone() for k, v in model.state_dict().items()}
    ema = {k: v + 0.01 if v.is_floating_point() else v for k, v in state.items()}
    meta = json.loads((checkpoint_dir / "config.json").read_text())
    root = tmp_path / "run" / "checkpoints"
    for step in (10, 20):
        write_checkpoint(
            root,
            step,
            rank=0,
            model_state=state,
            ema_state=ema,
            optimizer_state=None,
            trainer_state={"step": step},
            config_json=json.dumps(meta),
            recipe_json=None,
            normalizer=Normalizer.load(checkpoint_dir / "normalizer.json"),
        )
    policy = load_policy(tmp_path / "run", embodiments=(ROBOT,))
    assert policy.metadata["checkpoint"].endswith("step_00000020")
    loaded = policy.predict.model.state_dict()
    key = next(k for k, v in state.items() if v.is_floating_point())
    torch.testing.assert_close(loaded[key], ema[key])  # EMA weights preferred for deployment
    plain = load_policy(tmp_path / "run", weights="model").predict.model.state_dict()
    torch.testing.assert_close(plain[key], state[key])
    obs = {
        "observation/images/head": np.zeros((240, 320, 3), np.uint8),
        "observation/state": np.zeros(59),
        "prompt": "",
        "embodiment": "human",
    }
    assert policy.infer(parse_request(obs))["actions"].shape == (policy.action_horizon, 59)


def test_missing_files_are_clear_errors(checkpoint_dir, tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_policy(tmp_path / "nowhere")
    bare = tmp_path / "bare"
    shutil.copytree(checkpoint_dir, bare)
    (bare / "normalizer.json").unlink()
    with pytest.raises(CheckpointError, match="normalizer.json"):
        load_policy(bare)
    (bare / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="model.safetensors"):
        load_policy(bare)
