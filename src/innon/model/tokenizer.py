"""Prompt tokenizer: text -> (tokens, mask), pi0's way.

pi0 (openpi ``PaligemmaTokenizer``) cleans the prompt (strip, ``_`` and newlines to spaces), prepends
BOS, appends ``"\\n"`` and pads/truncates to ``max_len``. The PaliGemma tokenizer is read from a
checkpoint directory (``tokenizer.json``); tiny configs use a byte-level tokenizer built offline.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch

TOKENIZER_FILE = "tokenizer.json"


class PromptTokenizer:
    """Wraps a ``tokenizers.Tokenizer``; ``__call__(texts)`` gives LongTensor (B, L) and BoolTensor (B, L)."""

    def __init__(self, tokenizer, max_len: int, bos_id: int, pad_id: int = 0) -> None:
        self.tokenizer = tokenizer
        self.max_len = max_len
        self.bos_id = bos_id
        self.pad_id = pad_id

    @property
    def vocab_size(self) -> int:
        return self.tokenizer.get_vocab_size()

    def encode(self, text: str) -> list[int]:
        cleaned = text.strip().replace("_", " ").replace("\n", " ")
        ids = self.tokenizer.encode(cleaned, add_special_tokens=False).ids
        newline = self.tokenizer.encode("\n", add_special_tokens=False).ids
        return [self.bos_id, *ids, *newline]

    def __call__(self, texts: str | Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        if isinstance(texts, str):
            texts = [texts]
        tokens = torch.full((len(texts), self.max_len), self.pad_id, dtype=torch.long)
        mask = torch.zeros((len(texts), self.max_len), dtype=torch.bool)
        for i, t in enumerate(texts):
            ids = self.encode(t)[: self.max_len]
            tokens[i, : len(ids)] = torch.tensor(ids, dtype=torch.long)
            mask[i, : len(ids)] = True
        return tokens, mask

    def save(self, directory: str | Path) -> None:
        self.tokenizer.save(str(Path(directory) / TOKENIZER_FILE))

    @classmethod
    def from_dir(cls, directory: str | Path, max_len: int) -> PromptTokenizer:
        """Load ``tokenizer.json`` (PaliGemma's: BOS ``<bos>`` id 2, pad ``<pad>`` id 0) from a directory."""
        from tokenizers import Tokenizer

        path = Path(directory) / TOKENIZER_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no tokenizer.json (the PaliGemma tokenizer) in {directory}")
        tok = Tokenizer.from_file(str(path))
        bos = tok.token_to_id("<bos>")
        pad = tok.token_to_id("<pad>")
        if bos is None:
            raise ValueError(f"{path}: tokenizer has no <bos> token")
        return cls(tok, max_len=max_len, bos_id=bos, pad_id=0 if pad is None else pad)


def byte_tokenizer(max_len: int) -> PromptTokenizer:
    """An offline byte-level BPE tokenizer without merges: ids 0 <pad>, 1 <eos>, 2 <bos>, 3 <unk>, then 256 bytes."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=260,
        special_tokens=["<pad>", "<eos>", "<bos>", "<unk>"],
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator([""], trainer=trainer)
    return PromptTokenizer(tok, max_len=max_len, bos_id=2, pad_id=0)
