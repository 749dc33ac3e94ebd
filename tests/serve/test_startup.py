"""What `innon serve` refuses at startup, and what it refuses per request instead of guessing."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from innon.serve import CheckpointError, PolicyError, load_policy, parse_request
from innon.serve.policy import ServeConfigError
from innon.space.layout import DIM

from .conftest import ROBOT


def _obs(**extra) -> dict:
    rng = np.random.default_rng(0)
    return {
        "observation/images/head": rng.integers(0, 256, (240, 320, 3), dtype=np.uint8),
        "observation/state": rng.normal(size=DIM).astype(np.float32) * 0.1,
        "prompt": "pick up the cup",
        **extra,
    }


def _serve(argv, capsys) -> tuple[int, str]:
    from innon.cli import main

    code = main(["serve", *argv])
    return code, capsys.readouterr().err


# ------------------------------------------------------------------ embodiments (item 5)


def test_an_unknown_or_missing_embodiment_is_refused_naming_the_known_ones(serve_policy):
    assert serve_policy.metadata["embodiments"] == ["human", ROBOT]
    # g1_inspire is a built-in robot, but this checkpoint has no statistics for it: no fallback
    # to the human statistics
    with pytest.raises(PolicyError, match=r"unknown embodiment 'g1_inspire'.*\['human', 'innon_humanoid'\]"):
        serve_policy.infer(parse_request(_obs(embodiment="g1_inspire")))
    with pytest.raises(PolicyError, match=r"'embodiment': missing.*\['human', 'innon_humanoid'\]"):
        serve_policy.infer(parse_request(_obs()))
    with pytest.raises(
        PolicyError, match=r"no statistics for 'g1_inspire'; it knows \['human', 'innon_humanoid'\]"
    ):
        serve_policy.predict.stats_embodiment("g1_inspire")
    assert serve_policy.infer(parse_request(_obs(embodiment="human")))["embodiment"] == "human"


def test_embodiments_to_serve_are_checked_against_the_checkpoint(checkpoint_dir, tmp_path, capsys):
    with pytest.raises(ServeConfigError, match=r"'g1_inspire'.*no statistics.*\['human', 'innon_humanoid'\]"):
        load_policy(checkpoint_dir, embodiments=("g1_inspire",))
    with pytest.raises(ServeConfigError, match=r"'not_a_robot'.*no statistics"):
        load_policy(checkpoint_dir, embodiments=("not_a_robot",))
    code, err = _serve([str(checkpoint_dir), "--embodiments", "not_a_robot"], capsys)
    assert (
        code == 2 and "not_a_robot" in err and "innon_humanoid" in err and len(err.strip().splitlines()) == 1
    )
    # a checkpoint without human statistics (robot-only post-training) serves no human requests
    from innon.serve.checkpoint import write_random_checkpoint

    robot_only = load_policy(write_random_checkpoint(tmp_path / "robot", "tiny", (ROBOT,)))
    assert robot_only.metadata["embodiments"] == [ROBOT]
    with pytest.raises(PolicyError, match="unknown embodiment 'human'"):
        robot_only.infer(parse_request(_obs(embodiment="human")))


def test_robot_descriptions_are_resolved_at_startup_not_per_request(tmp_path, monkeypatch):
    from innon.serve.checkpoint import write_random_checkpoint

    ckpt = write_random_checkpoint(tmp_path / "g1", "tiny", ("human", "g1_inspire"))
    # no description anywhere, and any download fails at once (an unreachable proxy)
    monkeypatch.setenv("INNON_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("INNON_ROBOT_ASSETS", raising=False)
    for var in ("http_proxy", "https_proxy", "HTTP_PROXY", "HTTPS_PROXY"):
        monkeypatch.setenv(var, "http://127.0.0.1:9")
    monkeypatch.delenv("no_proxy", raising=False)
    monkeypatch.delenv("NO_PROXY", raising=False)
    with pytest.raises(ServeConfigError, match=r"robot 'g1_inspire'.*description.*not found"):
        load_policy(ckpt, assets=tmp_path / "empty")  # the default: every robot with statistics
    # the built-in robot is loaded once, at startup: a request only looks it up
    policy = load_policy(write_random_checkpoint(tmp_path / "ok", "tiny", ("human", ROBOT)))
    assert policy.robots.names() == (ROBOT,)
    assert policy.robots.get(ROBOT) is policy.robots.get(ROBOT)


# ------------------------------------------------------------------ startup checks (item 6)


def test_num_steps_and_message_size_must_be_positive(checkpoint_dir, capsys):
    for steps in (0, -3):
        with pytest.raises(ServeConfigError, match="num_steps"):
            load_policy(checkpoint_dir, num_steps=steps)
        code, err = _serve([str(checkpoint_dir), "--num-steps", str(steps)], capsys)
        assert code == 2 and "--num-steps" in err
    for mb in ("0", "-1", "1e-9"):  # 1e-9 MiB rounds to 0 bytes
        code, err = _serve([str(checkpoint_dir), "--max-message-mb", mb], capsys)
        assert code == 2 and ("max-message-mb" in err or "max_message_bytes" in err), err
    code, err = _serve([str(checkpoint_dir), "--max-connections", "0"], capsys)
    assert code == 2 and "--max-connections" in err


def test_a_nan_corrupted_checkpoint_refuses_to_start(checkpoint_dir, tmp_path, capsys):
    from safetensors.torch import load_file, save_file

    bad = tmp_path / "nan"
    shutil.copytree(checkpoint_dir, bad)
    weights = load_file(str(bad / "model.safetensors"))
    name = next(k for k, v in weights.items() if v.is_floating_point() and v.numel() > 10)
    weights[name].view(-1)[3] = float("nan")
    save_file(weights, str(bad / "model.safetensors"), metadata={"format": "pt"})
    with pytest.raises(CheckpointError, match=rf"{name}.*1 non-finite values.*corrupt"):
        load_policy(bad)
    code, err = _serve([str(bad), "--port", "0"], capsys)
    assert code == 2 and "non-finite" in err
    # NaN statistics are refused as well (Python's json reads NaN happily)
    bad_norm = tmp_path / "nan_norm"
    shutil.copytree(checkpoint_dir, bad_norm)
    d = json.loads((bad_norm / "normalizer.json").read_text())
    d["embodiments"]["human"]["action"]["q99"][0] = float("nan")
    (bad_norm / "normalizer.json").write_text(json.dumps(d))
    with pytest.raises(CheckpointError, match="normalizer.json.*non-finite statistics"):
        load_policy(bad_norm)


def test_finite_but_huge_states_and_joints_are_bad_requests(serve_policy):
    from innon.serve import RequestError

    state = np.zeros(DIM, np.float32)
    state[4] = 3e38
    with pytest.raises(RequestError, match=r"observation/state.*3e\+38 at index 4 is outside"):
        parse_request(_obs(embodiment="human", **{"observation/state": state}))
    with pytest.raises(RequestError, match="observation/joint_positions.*outside"):
        parse_request(
            {
                **{k: v for k, v in _obs().items() if k != "observation/state"},
                "embodiment": ROBOT,
                "observation/joint_positions": np.full(7, -1e30),
            }
        )
