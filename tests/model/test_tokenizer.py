"""Language reaches the model whole: the word-level tokenizer of the small configs, no silent cut."""

from __future__ import annotations

import warnings

import pytest
import torch

from innon.model import Human0, PromptTokenizer, PromptTooLongError, get_config, word_tokenizer

INSTRUCTIONS = ["pick up the purple cylinder", "reach for the red cube", "Pick up the BLUE ball."]


def _decoded(tok: PromptTokenizer, text: str) -> list[str]:
    ids, mask = tok([text])
    return [tok.tokenizer.id_to_token(int(i)) for i in ids[0][mask[0]]]


def test_word_tokenizer_keeps_every_word_of_the_instructions():
    tok = word_tokenizer(INSTRUCTIONS, max_len=16)
    assert tok.is_word_level
    # the tiny config's byte tokenizer cut these after 15 bytes ("pick up the pur")
    assert _decoded(tok, "pick up the purple cylinder") == [
        "<bos>",
        "pick",
        "up",
        "the",
        "purple",
        "cylinder",
    ]
    assert _decoded(tok, "Pick up the BLUE ball.") == ["<bos>", "pick", "up", "the", "blue", "ball", "."]
    vocab = tok.tokenizer.get_vocab()
    assert [vocab[t] for t in ("<pad>", "<eos>", "<bos>", "<unk>")] == [0, 1, 2, 3]


def test_unknown_words_map_to_unk_deterministically():
    tok = word_tokenizer(INSTRUCTIONS, max_len=16)
    unk = tok.tokenizer.token_to_id("<unk>")
    a, _ = tok(["pick up the teal pyramid"])
    b, _ = word_tokenizer(list(reversed(INSTRUCTIONS)), max_len=16)(["pick up the teal pyramid"])
    assert torch.equal(a, b)  # the vocabulary does not depend on the order it was given in
    assert a[0, 4].item() == a[0, 5].item() == unk
    assert a[0, 1].item() != unk
    assert tok.unknown_words(["pick up the teal pyramid"]) == ["pyramid", "teal"]


def test_extend_keeps_existing_ids_and_respects_the_embedding_table():
    tok = word_tokenizer(["reach for the red cube"], max_len=16)
    before = dict(tok.tokenizer.get_vocab())
    bigger, new = tok.extend(["pick up the purple cylinder"])
    assert new == ["cylinder", "pick", "purple", "up"]
    after = bigger.tokenizer.get_vocab()
    assert all(after[w] == i for w, i in before.items())
    assert sorted(after.values()) == list(range(len(after)))
    with pytest.raises(ValueError, match="does not fit the model's 10 embedding rows"):
        tok.extend(["pick up the purple cylinder"], capacity=10)


def test_too_long_prompt_is_an_error_in_serving_and_a_warning_once_in_training():
    tok = word_tokenizer(INSTRUCTIONS, max_len=5)
    long = "pick up the purple cylinder now"  # 1 + 6 tokens
    with pytest.raises(PromptTooLongError, match="7 tokens.*max_token_len 5") as e:
        tok([long])  # serving's default
    assert isinstance(e.value, ValueError)
    with pytest.warns(UserWarning, match="truncated to 5 tokens") as rec:
        ids, mask = tok([long, long, long], overflow="warn")
    assert len([w for w in rec if "truncated" in str(w.message)]) == 1  # once per distinct prompt
    assert mask.all() and ids.shape == (3, 5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tok([long], overflow="warn")  # already warned about: silent now, but it was reported


def test_small_configs_use_the_word_tokenizer_and_it_round_trips_through_a_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = Human0(get_config("tiny"))
    assert model.tokenizer.is_word_level
    assert model.fit_vocabulary(INSTRUCTIONS) == sorted(
        {"pick", "up", "the", "purple", "cylinder", "reach", "for", "red", "cube", "blue", "ball", "."}
    )
    assert model.fit_vocabulary(INSTRUCTIONS) == []
    ids, _ = model.tokenize(["pick up the purple cylinder"])
    model.save_pretrained(tmp_path)
    back = Human0.from_pretrained(tmp_path)
    assert back.tokenizer.is_word_level
    assert torch.equal(back.tokenize(["pick up the purple cylinder"])[0], ids)
    assert back.tokenizer.tokenizer.get_vocab() == model.tokenizer.tokenizer.get_vocab()
    with pytest.raises(PromptTooLongError):
        back.tokenize([" ".join(["pick"] * 20)])


def test_config_vocabulary_is_in_the_tokenizer():
    cfg = get_config("tiny", vocabulary=("grab the mug",))
    model = Human0(cfg)
    assert model.tokenizer.unknown_words(["grab the mug"]) == []
    assert type(cfg).from_dict(cfg.to_dict()) == cfg  # the word list survives JSON
