"""Subgoal proposals from the goal text alone, p_LLM(w | g) (paper section 2.1): any proposer behind one
interface (`SubgoalProposer`), ours from the small LM (`LMProposer`), and how often a proposal covers the
correct next subgoal.
"""
from __future__ import annotations

import abc
from itertools import groupby

import numpy as np

from hip_lite.envs import get_domain
from hip_lite.envs.base import words
from hip_lite.envs.datasets import OracleDataset
from hip_lite.task.language import LanguageModel


class SubgoalProposer(abc.ABC):
    """Anything that proposes candidate subgoals from the goal text alone.

    To plug in another LLM (a local model, an HTTP endpoint), subclass this and implement
    `propose`, e.g. by prompting with a few (goal, plan) examples and parsing one subgoal per
    sample; the classifier and the rest of HiP only ever see the returned strings.
    """

    @abc.abstractmethod
    def propose(self, goal: str, M: int, rng: np.random.Generator) -> list[str]:
        """Up to M distinct candidate subgoals for `goal`."""


class LMProposer(SubgoalProposer):
    """The M most likely well-formed subgoals of our small LM, p_LLM(w | g), for a goal.

    `decoding="top"` (the default) finds them exactly by best-first search
    (`LanguageModel.most_likely`); `decoding="sample"` draws rounds of M samples with temperature and
    keeps the M most frequent, which approximates the same top M but misses a subgoal the LM gives
    1 % or less (measured on unseen object-arrange goals: some "place <object> in blue box" get
    0.1-4 %, and on 300 unseen tasks sampling covered 92.3 % of the correct subgoals, the search 99.6 %).
    `copy_goal_words` constrains decoding to the goal's words plus the subgoal grammar's own
    (`Domain.subgoal_words`), and accepts a subgoal only if every phrase it copies (a run of words
    outside the grammar's) is a phrase of the goal: a small LM otherwise writes object names the goal
    never mentions (12 % of its unseen object-arrange candidates), or splices two of them ("black
    gadget" from "olive gadget" and "black ball"), which a few-shot LLM rarely does. A text it rejects
    counts as malformed.
    """

    def __init__(self, lm: LanguageModel, env: str, decoding: str = "top", temperature: float = 1.0,
                 rounds: int = 4, max_rounds: int = 10, copy_goal_words: bool = True):
        if decoding not in ("top", "sample"):
            raise ValueError(f"decoding must be 'top' or 'sample', not {decoding!r}")
        self.lm, self.domain, self.decoding = lm, get_domain(env), decoding
        self.temperature, self.rounds, self.max_rounds = temperature, rounds, max_rounds
        self.copy_goal_words = copy_goal_words
        self.samples = self.malformed = 0

    def well_formed(self, subgoal: str) -> bool:
        try:
            self.domain.parse_subgoal(subgoal)
        except ValueError:
            return False
        return True

    def acceptable(self, goal: str, subgoal: str) -> bool:
        """Well formed and, with `copy_goal_words`, copying only phrases of the goal."""
        return self.well_formed(subgoal) and (not self.copy_goal_words or
                                              copies_goal_phrases(goal, subgoal, self.domain.subgoal_words))

    def allowed_words(self, goal: str) -> set[str] | None:
        return set(words(goal)) | set(self.domain.subgoal_words) if self.copy_goal_words else None

    def propose(self, goal: str, M: int, rng: np.random.Generator) -> list[str]:
        if self.decoding == "top":   # deterministic: `rng` is not used
            return [text for text, _ in self.most_likely(goal, M)]
        return self._most_frequent(goal, M, rng)

    def most_likely(self, goal: str, M: int) -> list[tuple[str, float]]:
        """The M most likely acceptable subgoals with their log-probabilities under the LM, best first."""
        found, rejected = self.lm.most_likely(goal, M, self.allowed_words(goal), accept=lambda w: self.acceptable(goal, w))
        self.samples += len(found) + rejected
        self.malformed += rejected
        return found

    def _most_frequent(self, goal: str, M: int, rng: np.random.Generator) -> list[str]:
        allowed = self.allowed_words(goal)
        counts: dict[str, int] = {}   # insertion-ordered: ties go to the first drawn
        draws = self.rounds           # the first `rounds` rounds in one batch, then one round at a time
        for _ in range(self.rounds, self.max_rounds + 1):
            for w in self.lm.sample(goal, draws * M, rng, self.temperature, allowed):
                self.samples += 1
                if not self.acceptable(goal, w):
                    self.malformed += 1
                else:
                    counts[w] = counts.get(w, 0) + 1
            if len(counts) >= M:
                break
            draws = 1
        return sorted(counts, key=lambda w: -counts[w])[:M]


def copies_goal_phrases(goal: str, subgoal: str, grammar_words) -> bool:
    """Whether every run of the subgoal's words outside `grammar_words` occurs, in order and
    contiguous, in the goal ("place red mug in blue box" copies "red mug")."""
    goal_text = f" {' '.join(words(goal))} "
    runs = [list(run) for grammar, run in groupby(words(subgoal), key=lambda w: w in grammar_words) if not grammar]
    return all(f" {' '.join(run)} " in goal_text for run in runs)



def coverage(proposer: SubgoalProposer, data: OracleDataset, M: int, rng: np.random.Generator) -> float:
    """How often the correct next subgoal is among the proposer's M candidates."""
    return float(np.mean([w in proposer.propose(g, M, rng) for g, w in zip(data.goals, data.subgoals)]))
