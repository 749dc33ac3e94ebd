"""Action-chunk broker: when to ask the policy again and which action to execute now.

The policy returns a chunk of H actions predicted at step s for steps s .. s+H-1. The broker
replans every ``replan_every`` steps (or when the newest chunk runs out) and, at step t, returns
either the newest chunk's entry for t or, with temporal ensembling (ACT, Zhao et al. 2023), the
average of every stored chunk's entry for t, weighted ``exp(-decay * i)`` with i = 0 for the
oldest chunk (ACT's convention: older predictions weigh more, which smooths replans).
Non-finite entries are passed through untouched: the safety filter (applied last) handles them.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BrokerConfig:
    replan_every: int = 10
    ensemble: bool = False
    ensemble_decay: float = 0.1

    def __post_init__(self):
        if self.replan_every < 1:
            raise ValueError(f"replan_every must be >= 1, got {self.replan_every}")
        if self.ensemble_decay < 0:
            raise ValueError(f"ensemble_decay must be >= 0, got {self.ensemble_decay}")


class ChunkBroker:
    def __init__(self, config: BrokerConfig = BrokerConfig()):
        self.config = config
        self._chunks: deque[tuple[int, np.ndarray]] = deque()
        self._last_used_start: int | None = None

    def reset(self) -> None:
        self._chunks.clear()
        self._last_used_start = None

    def needs_plan(self, step: int) -> bool:
        if not self._chunks:
            return True
        start, chunk = self._chunks[-1]
        age = step - start
        return age >= self.config.replan_every or age >= len(chunk)

    def add(self, step: int, chunk: np.ndarray) -> None:
        """Store a chunk predicted at ``step`` (its row 0 is the action for ``step``)."""
        chunk = np.asarray(chunk, dtype=np.float64)
        if chunk.ndim != 2 or len(chunk) == 0:
            raise ValueError(f"an action chunk is (H, D) with H >= 1, got {chunk.shape}")
        if self._chunks and self._chunks[-1][1].shape[1] != chunk.shape[1]:
            raise ValueError(f"chunk width changed from {self._chunks[-1][1].shape[1]} to {chunk.shape[1]}")
        self._chunks.append((step, chunk))
        if not self.config.ensemble:
            while len(self._chunks) > 1:
                self._chunks.popleft()

    def action(self, step: int) -> tuple[np.ndarray, bool]:
        """The action for ``step`` and whether it comes from a chunk not used before (a replan)."""
        # drop expired chunks (chunks may differ in length, so not only from the left)
        self._chunks = deque((s, c) for s, c in self._chunks if step - s < len(c))
        if not self._chunks or step < self._chunks[-1][0]:
            raise RuntimeError(f"no action chunk covers step {step}: call add() first")
        newest = self._chunks[-1][0]
        replanned = newest != self._last_used_start
        self._last_used_start = newest
        if not self.config.ensemble:
            start, chunk = self._chunks[-1]
            return chunk[step - start].copy(), replanned
        rows = np.stack([chunk[step - start] for start, chunk in self._chunks])
        w = np.exp(-self.config.ensemble_decay * np.arange(len(rows)))
        return (w[:, None] * rows).sum(0) / w.sum(), replanned
