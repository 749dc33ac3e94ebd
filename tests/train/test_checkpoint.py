"""Checkpoints are written atomically and only the last K are kept."""

from __future__ import annotations

import pytest
import torch

from innon.train import checkpoint as ck


def _write(root, step, keep=2, write_model=None):
    return ck.write_checkpoint(
        root,
        step,
        rank=0,
        model_state={"w": torch.full((3,), float(step))},
        write_model=write_model,
        ema_state=None,
        optimizer_state={"state": {}, "param_groups": []},
        trainer_state={"step": step, "sampler": {"position": step}},
        config_json="{}",
        recipe_json="{}",
        keep_last=keep,
    )


def test_keep_last_k(tmp_path):
    for s in (1, 2, 3, 4):
        _write(tmp_path, s, keep=2)
    assert [s for s, _ in ck.list_checkpoints(tmp_path)] == [3, 4]
    assert ck.latest_checkpoint(tmp_path).name == "step_00000004"
    assert float(ck.load_weights(ck.latest_checkpoint(tmp_path) / "model.safetensors")["w"][0]) == 4.0
    st = ck.read_checkpoint(ck.latest_checkpoint(tmp_path))
    assert st["trainer_state"]["sampler"] == {"position": 4}


def test_a_failed_write_leaves_the_previous_checkpoint(tmp_path):
    _write(tmp_path, 1)

    def crash(d):
        (d / "model.safetensors").write_bytes(b"half a file")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        _write(tmp_path, 2, write_model=crash)
    # readers only ever see the complete step 1; the half-written step 2 sits under a temp name
    assert [s for s, _ in ck.list_checkpoints(tmp_path)] == [1]
    assert (tmp_path / ".tmp_step_00000002").is_dir()
    # an incomplete directory under the final name (no trainer_state.json) is not a checkpoint
    (tmp_path / "step_00000009").mkdir()
    assert ck.latest_checkpoint(tmp_path).name == "step_00000001"
    # the next successful write replaces the stale temp dir and prunes it
    _write(tmp_path, 2)
    _write(tmp_path, 3)
    assert not (tmp_path / ".tmp_step_00000002").exists()
    assert [s for s, _ in ck.list_checkpoints(tmp_path)] == [2, 3]


def test_missing_rng_state_is_a_clear_error(tmp_path):
    p = _write(tmp_path, 1)
    with pytest.raises(ck.CheckpointError, match="no RNG state for rank 1"):
        ck.read_checkpoint(p, rank=1)
