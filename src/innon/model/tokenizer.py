"""Prompt tokenizer: text -> (tokens, mask), pi0's way, never cutting a prompt silently.

pi0 (openpi ``PaliGemmaTokenizer``) cleans the prompt (strip, ``_`` and newlines to spaces), prepends
BOS, appends ``"\\n"`` and pads to ``max_len``. The PaliGemma tokenizer is read from a checkpoint
directory (``tokenizer.json``). The small configs (``tiny``, ``mini``) use a word-level vocabulary
built offline (:func:`word_tokenizer`): lower-cased words and punctuation marks, ids
0 ``<pad>``, 1 ``<eos>``, 2 ``<bos>``, 3 ``<unk>``, then the words; a word outside the vocabulary
becomes ``<unk>`` (deterministically), which is how a word never seen in training looks to the
model. The trainer adds the training tasks' words at the start of a run (:meth:`PromptTokenizer.extend`)
and the vocabulary is saved with every checkpoint (``tokenizer.json``).

A prompt longer than ``max_len`` is never cut silently: ``overflow="error"`` (the default, what
serving uses) raises :class:`PromptTooLongError`; ``overflow="warn"`` (training) warns once per
distinct prompt and then truncates.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Literal

import torch

TOKENIZER_FILE = "tokenizer.json"
SPECIAL_TOKENS = ("<pad>", "<eos>", "<bos>", "<unk>")  # ids 0..3 of the offline tokenizers
UNK = "<unk>"

Overflow = Literal["error", "warn"]


class PromptTooLongError(ValueError):
    """A prompt needs more tokens than the model's ``max_token_len`` (a bad request when serving)."""

    def __init__(self, prompt: str, length: int, max_len: int) -> None:
        super().__init__(
            f"prompt {prompt!r} is {length} tokens with BOS, more than the model's max_token_len "
            f"{max_len}: shorten it (the model would not see it whole)"
        )
        self.prompt, self.length, self.max_len = prompt, length, max_len


def clean_prompt(text: str) -> str:
    """openpi's cleaning: strip, ``_`` and newlines to spaces."""
    return text.strip().replace("_", " ").replace("\n", " ")


class PromptTokenizer:
    """Wraps a ``tokenizers.Tokenizer``; ``__call__(texts)`` gives LongTensor (B, L) and BoolTensor (B, L)."""

    def __init__(self, tokenizer, max_len: int, bos_id: int, pad_id: int = 0) -> None:
        self.tokenizer = tokenizer
        self.max_len = max_len
        self.bos_id = bos_id
        self.pad_id = pad_id
        self._warned: set[str] = set()

    @property
    def vocab_size(self) -> int:
        return self.tokenizer.get_vocab_size()

    @property
    def is_word_level(self) -> bool:
        from tokenizers import models

        return isinstance(self.tokenizer.model, models.WordLevel)

    def encode(self, text: str) -> list[int]:
        """BOS + the cleaned prompt's ids + the end marker (``"\\n"``; none for word-level), unpadded."""
        ids = self.tokenizer.encode(clean_prompt(text), add_special_tokens=False).ids
        newline = self.tokenizer.encode("\n", add_special_tokens=False).ids
        return [self.bos_id, *ids, *newline]

    def __call__(
        self, texts: str | Sequence[str], overflow: Overflow = "error"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if isinstance(texts, str):
            texts = [texts]
        tokens = torch.full((len(texts), self.max_len), self.pad_id, dtype=torch.long)
        mask = torch.zeros((len(texts), self.max_len), dtype=torch.bool)
        for i, t in enumerate(texts):
            ids = self.encode(t)
            if len(ids) > self.max_len:
                self._overflow(t, len(ids), overflow)
                ids = ids[: self.max_len]
            tokens[i, : len(ids)] = torch.tensor(ids, dtype=torch.long)
            mask[i, : len(ids)] = True
        return tokens, mask

    def _overflow(self, text: str, length: int, overflow: Overflow) -> None:
        err = PromptTooLongError(text, length, self.max_len)
        if overflow == "error":
            raise err
        if overflow != "warn":
            raise ValueError(f"overflow {overflow!r}: expected 'error' or 'warn'")
        if text not in self._warned:  # once per distinct prompt, not once per sample
            self._warned.add(text)
            warnings.warn(f"{err}; truncated to {self.max_len} tokens", stacklevel=3)

    # ------------------------------------------------------------------ word-level vocabulary
    def words(self, texts: Iterable[str]) -> list[str]:
        """The distinct words (tokens after cleaning, lower-casing and splitting) of ``texts``, sorted."""
        return _words(self.tokenizer, texts)

    def unknown_words(self, texts: Iterable[str]) -> list[str]:
        vocab = self.tokenizer.get_vocab()
        return [w for w in self.words(texts) if w not in vocab]

    def extend(self, texts: Iterable[str], capacity: int | None = None) -> tuple[PromptTokenizer, list[str]]:
        """A word-level tokenizer with the unknown words of ``texts`` appended (sorted), and those words.

        Existing ids keep their meaning (a checkpoint's embeddings stay valid); ``capacity``: the
        embedding table's rows, which the vocabulary must fit.
        """
        if not self.is_word_level:
            raise ValueError(
                "only a word-level tokenizer learns words (this one is byte-level or PaliGemma's)"
            )
        new = self.unknown_words(texts)
        vocab = dict(self.tokenizer.get_vocab())
        if capacity is not None and len(vocab) + len(new) > capacity:
            raise ValueError(
                f"word vocabulary of {len(vocab) + len(new)} tokens does not fit the model's "
                f"{capacity} embedding rows (backbone vocab_size): use a config with a larger vocab_size"
            )
        if not new:
            return self, []
        for w in new:
            vocab[w] = len(vocab)
        out = PromptTokenizer(_word_level(vocab), self.max_len, self.bos_id, self.pad_id)
        out._warned = set(self._warned)
        return out, new

    # ------------------------------------------------------------------ persistence
    def save(self, directory: str | Path) -> None:
        self.tokenizer.save(str(Path(directory) / TOKENIZER_FILE))

    @classmethod
    def from_dir(cls, directory: str | Path, max_len: int) -> PromptTokenizer:
        """Load ``tokenizer.json`` (PaliGemma's: BOS ``<bos>`` id 2, pad ``<pad>`` id 0) from a directory."""
        from .files import ModelFileError, load_tokenizer

        path = Path(directory) / TOKENIZER_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no tokenizer.json (the PaliGemma tokenizer) in {directory}")
        tok = load_tokenizer(path)  # a malformed file: one line naming it, not a tokenizers traceback
        bos = tok.token_to_id("<bos>")
        pad = tok.token_to_id("<pad>")
        if bos is None:
            raise ModelFileError(f"{path}: tokenizer has no <bos> token")
        return cls(tok, max_len=max_len, bos_id=bos, pad_id=0 if pad is None else pad)


def _word_level(vocab: dict[str, int]):
    from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers

    tok = Tokenizer(models.WordLevel(vocab, unk_token=UNK))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()  # words (\w+) and runs of punctuation
    tok.decoder = decoders.WordPiece()  # joins with spaces
    return tok


def _words(tok, texts: Iterable[str]) -> list[str]:
    norm, pre = tok.normalizer, tok.pre_tokenizer
    out: set[str] = set()
    for t in texts:
        s = clean_prompt(t)
        s = norm.normalize_str(s) if norm is not None else s
        out.update(w for w, _ in pre.pre_tokenize_str(s))
    return sorted(out)


def word_tokenizer(words: Iterable[str], max_len: int, capacity: int | None = None) -> PromptTokenizer:
    """An offline word-level tokenizer: ids 0 <pad>, 1 <eos>, 2 <bos>, 3 <unk>, then the distinct
    (lower-cased) words of ``words`` in sorted order; anything else maps to <unk>."""
    base = PromptTokenizer(_word_level({t: i for i, t in enumerate(SPECIAL_TOKENS)}), max_len, 2, 0)
    return base.extend(list(words), capacity)[0]


def byte_tokenizer(max_len: int) -> PromptTokenizer:
    """An offline byte-level BPE tokenizer without merges: ids 0 <pad>, 1 <eos>, 2 <bos>, 3 <unk>, then 256 bytes."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=260,
        special_tokens=list(SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator([""], trainer=trainer)
    return PromptTokenizer(tok, max_len=max_len, bos_id=2, pad_id=0)
