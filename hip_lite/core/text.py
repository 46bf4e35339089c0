"""The frozen text encoder l_enc(w) as its readers see it: the video model and the baselines.

The paper reads subgoals through a frozen Flan-T5; here the task level's LM stands in (`task.language`).
Its readers sit below the task level or beside it, so they take it as an argument of this interface, and
look its per-word states up by string: a dataset's thousands of rows hold a few hundred distinct subgoals.
"""
from __future__ import annotations

from typing import Protocol

import torch

TEXT_TOKENS = 12   # words kept per subgoal (the longest subgoal has fewer)
GOAL_TOKENS = 20   # words kept per goal, for a video model conditioned on the whole goal (UniPi; the longest has 17)


class TextEncoder(Protocol):
    """The frozen text encoder: the paper's Flan-T5, here the task level's LM."""
    cfg: object            # its `dim` is the width of the word states

    def encode_tokens(self, texts: list[str], length: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-word states (N, length, dim) and their valid mask (N, length)."""


class SubgoalTokens:
    """Frozen per-word LM states of each distinct subgoal (or goal: `length` = GOAL_TOKENS), computed once
    and looked up by string."""

    def __init__(self, lm: TextEncoder, length: int = TEXT_TOKENS):
        self.lm, self.length, self.table = lm, length, {}

    def __call__(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        missing = [t for t in dict.fromkeys(texts) if t not in self.table]
        if missing:
            states, mask = self.lm.encode_tokens(missing, self.length)
            self.table.update({t: (s, m) for t, s, m in zip(missing, states, mask)})
        pairs = [self.table[t] for t in texts]
        return torch.stack([s for s, _ in pairs]), torch.stack([m for _, m in pairs])
