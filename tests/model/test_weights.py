"""Persistence: save/load round trip, pi0 checkpoints in LeRobot's layout, tokenizers, parameter counts."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import save_file

from innon.model import Human0, PromptTokenizer, byte_tokenizer, get_config, list_configs
from innon.model.describe import PI0_PUBLISHED, describe
from innon.model.pi0_weights import CheckpointError

from .conftest import make_batch

# LeRobot 0.6.1 PI0Policy layout, written out independently of the loader's own table
_LEROBOT = {
    "vision_tower.": "model.paligemma_with_expert.paligemma.model.vision_tower.vision_model.",
    "vision_proj.": "model.paligemma_with_expert.paligemma.model.multi_modal_projector.linear.",
    "language_model.": "model.paligemma_with_expert.paligemma.model.language_model.",
    "action_expert.": "model.paligemma_with_expert.gemma_expert.model.",
}


def _pi0_tiny_cfg(**kw):
    return get_config(
        "tiny",
        projections="pi0",
        state_dim=32,
        action_dim=32,
        discriminator=get_config("pi0").discriminator,
        **kw,
    )


def write_lerobot_checkpoint(model: Human0, directory, tokenizer: PromptTokenizer | None = None) -> dict:
    """A pi0 state dict with exactly LeRobot's key names (lm_heads included, embed tied to lm_head)."""
    out = {}
    for k, v in model.state_dict().items():
        for ours, theirs in _LEROBOT.items():
            if k.startswith(ours):
                k2 = theirs + k[len(ours) :]
                break
        else:
            k2 = "model." + k  # state_proj, action_in_proj, action_out_proj, action_time_mlp_*
        out[k2] = v.clone()
    emb = out.pop("model.paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight")
    out["model.paligemma_with_expert.paligemma.lm_head.weight"] = (
        emb  # openpi's conversion keeps only the tied head
    )
    out["model.paligemma_with_expert.gemma_expert.lm_head.weight"] = torch.randn(7, model.cfg.expert.width)
    directory.mkdir(parents=True, exist_ok=True)
    save_file(out, str(directory / "model.safetensors"))
    (directory / "config.json").write_text(
        json.dumps({"type": "pi0", "chunk_size": model.cfg.action_horizon})
    )
    if tokenizer is not None:
        tokenizer.save(directory)
    return out


def test_save_load_round_trip_is_exact(tmp_path, batch):
    torch.manual_seed(3)
    model = Human0(get_config("tiny")).eval()
    model.save_pretrained(tmp_path / "ckpt")
    back = Human0.from_pretrained(tmp_path / "ckpt").eval()
    assert back.cfg == model.cfg
    a, b = model.state_dict(), back.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    noise = torch.randn(3, model.cfg.action_horizon, 59)
    assert torch.equal(model.sample_actions(batch, noise=noise), back.sample_actions(batch, noise=noise))
    assert torch.equal(back.tokenize("pour")[0], model.tokenize("pour")[0])
    assert not list(tmp_path.glob("ckpt/*.tmp"))


def test_from_pretrained_rejects_a_lerobot_directory(tmp_path):
    write_lerobot_checkpoint(Human0(_pi0_tiny_cfg()), tmp_path)
    with pytest.raises(ValueError, match="from_pi0_checkpoint"):
        Human0.from_pretrained(tmp_path)


def test_pi0_checkpoint_into_human0_reports_loaded_reinitialised_unexpected(tmp_path):
    torch.manual_seed(0)
    src = Human0(_pi0_tiny_cfg())
    written = write_lerobot_checkpoint(src, tmp_path, tokenizer=byte_tokenizer(16))
    model, report = Human0.from_pi0_checkpoint(tmp_path, get_config("tiny"))
    reinit = dict(report.reinitialised)
    assert "size changed" in reinit["action_in_proj.weight"]
    assert "action_in_proj.bias" in reinit and "action_in_proj.bias" not in report.loaded
    assert any(k.startswith("state_mlp.") for k in reinit) and any(
        k.startswith("discriminator.") for k in reinit
    )
    assert set(report.unexpected) == {
        "model.state_proj.weight",
        "model.state_proj.bias",
        "model.action_out_proj.weight",
        "model.action_out_proj.bias",
        "model.paligemma_with_expert.gemma_expert.lm_head.weight",
    }
    assert "action_time_mlp_in.weight" in report.loaded  # same size in both: kept from pi0
    ours = model.state_dict()
    assert torch.equal(
        ours["language_model.embed_tokens.weight"],
        written["model.paligemma_with_expert.paligemma.lm_head.weight"],
    )
    for k, v in src.state_dict().items():
        if k.startswith(("vision_tower.", "vision_proj.", "language_model.", "action_expert.")):
            assert torch.equal(ours[k], v), k
    assert report.tokenizer and model.tokenizer is not None
    assert "re-initialised" in report.summary()


def test_pi0_checkpoint_into_pi0_config_is_complete_and_exact(tmp_path, batch):
    torch.manual_seed(0)
    src = Human0(_pi0_tiny_cfg()).eval()
    write_lerobot_checkpoint(src, tmp_path)
    model, report = Human0.from_pi0_checkpoint(tmp_path, _pi0_tiny_cfg())
    assert report.reinitialised == [] and report.unexpected == [
        "model.paligemma_with_expert.gemma_expert.lm_head.weight"
    ]
    b = make_batch(src)
    noise = torch.randn(3, src.cfg.action_horizon, 32)
    assert torch.equal(model.eval().sample_actions(b, noise=noise), src.sample_actions(b, noise=noise))


def test_pi0_checkpoint_shape_mismatch_is_a_clear_error(tmp_path):
    write_lerobot_checkpoint(Human0(_pi0_tiny_cfg()), tmp_path)
    bigger = _pi0_tiny_cfg()
    bigger = bigger.replace(
        backbone=bigger.backbone.__class__(**{**bigger.backbone.__dict__, "mlp_dim": 320})
    )
    with pytest.raises(
        CheckpointError, match=r"language_model\.layers\.0\.mlp\.gate_proj\.weight.*\(320, 256\)"
    ):
        Human0.from_pi0_checkpoint(tmp_path, bigger)


def test_pi0_checkpoint_missing_backbone_tensor_is_an_error(tmp_path):
    written = write_lerobot_checkpoint(Human0(_pi0_tiny_cfg()), tmp_path)
    written.pop("model.paligemma_with_expert.gemma_expert.model.layers.1.mlp.up_proj.weight")
    save_file(written, str(tmp_path / "model.safetensors"))
    with pytest.raises(CheckpointError, match="action_expert.layers.1.mlp.up_proj.weight"):
        Human0.from_pi0_checkpoint(tmp_path, get_config("tiny"))


def test_prompt_tokenizer_is_pi0_style(tmp_path):
    tok = byte_tokenizer(12)
    with pytest.warns(UserWarning, match="more than the model's max_token_len 12"):
        ids, mask = tok(["a_b", "x" * 40], overflow="warn")
    assert ids.shape == mask.shape == (2, 12)
    newline = tok.tokenizer.encode("\n", add_special_tokens=False).ids
    assert ids[0, 0].item() == tok.bos_id and mask[0].sum().item() == 1 + 3 + len(newline)
    assert tok.tokenizer.decode(ids[0, 1:4].tolist()) == "a b"  # "_" -> " " as openpi
    assert mask[1].all() and not mask[0, -1]
    tok.save(tmp_path)
    back = PromptTokenizer.from_dir(tmp_path, 12)
    assert torch.equal(back(["a_b"])[0], ids[:1])
    with pytest.raises(FileNotFoundError, match="tokenizer.json"):
        PromptTokenizer.from_dir(tmp_path / "nope", 12)


def test_registry_and_parameter_counts():
    # the built-in configs at least: a new `_REGISTRY` entry is one more, checked below by itself
    assert {"human0", "pi0", "small", "tiny", "mini", "pi0-mini", "pi0-tiny", "pi0-small"} <= set(
        list_configs()
    )
    with pytest.raises(KeyError, match="known"):
        get_config("huge")
    human0, pi0 = describe(get_config("human0")), describe(get_config("pi0"))
    assert abs(human0["total"] / pi0["total"] - 1) < 0.02
    assert abs(human0["total"] / PI0_PUBLISHED - 1) < 0.02
    tiny = describe(get_config("tiny"))["total"]
    assert 1e6 < tiny < 1e7
    assert tiny == sum(p.numel() for p in Human0(get_config("tiny")).parameters())


@pytest.mark.parametrize("name", list_configs())
def test_every_model_config_builds(name):
    d = describe(get_config(name))  # built on meta; it asserts that its components cover the model
    assert d["config"] == name and d["total"] > 0


def test_mini_configs_for_the_quick_evaluation():
    mini, twin = get_config("mini"), get_config("pi0-mini")
    # images large enough for a 6 cm object (~25 px of the 320 px frame) to stay > 6 px wide
    assert mini.vision.image_size >= 96 and 25 * mini.vision.image_size / 320 > 6
    assert mini.action_horizon == 16 and mini.tokenizer == "word" and mini.discriminator.enabled
    assert 1e6 < describe(mini)["total"] < 1e7
    # the stock-pi0-projection twin: same trunk, pi0's linear 32-d projections, no discriminator
    assert (twin.projections, twin.state_dim, twin.action_dim) == ("pi0", 32, 32)
    assert not twin.discriminator.enabled
    assert (twin.vision, twin.backbone, twin.expert) == (mini.vision, mini.backbone, mini.expert)
    for name in ("tiny", "small"):
        assert get_config(f"pi0-{name}").backbone == get_config(name).backbone


def test_meta_build_then_materialise_matches(tmp_path, batch):
    """Build on meta, to_empty, load the weights, recompute the non-persistent buffers: same outputs."""
    torch.manual_seed(0)
    ref = Human0(get_config("tiny")).eval()
    with torch.device("meta"):
        m = Human0(get_config("tiny"))
    m = m.to_empty(device="cpu").eval()
    m.load_state_dict(ref.state_dict())
    m.reset_non_persistent_buffers()
    noise = torch.randn(3, ref.cfg.action_horizon, 59)
    assert torch.equal(m.sample_actions(batch, noise=noise), ref.sample_actions(batch, noise=noise))


def test_describe_command_prints_json(capsys):
    from innon.model.commands import ModelDescribe

    assert ModelDescribe(name="tiny", json=True).run() == 0
    info = json.loads(capsys.readouterr().out)
    assert info["total"] == sum(info["components"].values()) == describe(get_config("tiny"))["total"]
