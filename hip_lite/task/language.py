"""The language level's stand-in for GPT-3.5 and Flan-T5: a small causal transformer LM, trained on text only.

The LM models p_LLM(w | g): it reads a goal and writes one subgoal. It is trained on (goal,
subgoal) pairs from the plans of train tasks of every domain, and never sees an observation, so
(like the paper's few-shot-prompted GPT-3.5) it proposes subgoals that may be done already or
infeasible in the current scene; grounding them is the classifier's job.

Word-level, because the goal and subgoal language is a small closed vocabulary: a sample is then
a sequence of real words, sequences are short (~30 tokens), and the model stays tiny. Any other
model can propose subgoals through the `SubgoalProposer` interface.
"""
from __future__ import annotations

import functools
import heapq
from dataclasses import asdict, dataclass, replace
from typing import Callable

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel, time_record
from hip_lite.core.scales import get_scale
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.envs import DOMAINS
from hip_lite.envs.base import words

PAD, BOS, SEP, EOS = "<pad>", "<bos>", "<sep>", "<eos>"
CODE_VERSION = "language-model-1"


@dataclass(frozen=True)
class LanguageModelConfig:
    train_tasks: int = 2000       # train tasks per domain whose plans form the corpus
    dim: int = 128
    layers: int = 3
    heads: int = 4
    context: int = 40
    steps: int = 8000
    batch_size: int = 64
    lr: float = 1e-3
    seed: int = 0


def language_model_config(scale: str) -> LanguageModelConfig:
    """`full`: 2000 tasks per domain, 8000 steps (2000 left a fifth of the subgoals uncovered); `ci`: a quick run
    (120 steps: its loss falls to about a sixth, which is all notebook 02 shows of it)."""
    full = LanguageModelConfig()
    return full if get_scale(scale).name == "full" else replace(full, train_tasks=64, steps=120)


def corpus(train_tasks: int, seed: int = 0) -> list[tuple[str, str]]:
    """(goal, subgoal) pairs from the plans of `train_tasks` seen tasks of every domain (text only). A new
    domain so retrains the LM, and then f_phi and the video models, whose identities hold its fingerprint."""
    return [(domain.goal_text(task), w) for domain in DOMAINS.values()
            for task in domain.sample_tasks("seen", train_tasks, seed, purpose="train") for w in domain.plan_of(task)]


class Vocabulary:
    """Word <-> id, with the special tokens first."""

    def __init__(self, itos: list[str]):
        self.itos = list(itos)
        self.stoi = {w: i for i, w in enumerate(self.itos)}

    @classmethod
    def from_texts(cls, texts: list[str]) -> "Vocabulary":
        return cls([PAD, BOS, SEP, EOS] + sorted({w for t in texts for w in words(t)}))

    def __len__(self) -> int:
        return len(self.itos)

    def encode(self, text: str) -> list[int]:
        """Word ids; raises ValueError naming words outside the vocabulary."""
        unknown = [w for w in words(text) if w not in self.stoi]
        if unknown:
            raise ValueError(f"word(s) {', '.join(map(repr, unknown))} are not in the language model's vocabulary")
        return [self.stoi[w] for w in words(text)]

    def decode(self, ids) -> str:
        """Words up to the first <eos>; a stray special token stays visible, so the text is malformed."""
        out = []
        for i in ids:
            if self.itos[i] in (EOS, PAD):
                break
            out.append(self.itos[i])
        return " ".join(out)


class LanguageModel(nn.Module):
    """A small GPT: token + position embeddings, causal transformer blocks, tied output layer."""

    def __init__(self, cfg: LanguageModelConfig, vocab: Vocabulary):
        super().__init__()
        self.cfg, self.vocab = cfg, vocab
        self.tok = nn.Embedding(len(vocab), cfg.dim)
        nn.init.normal_(self.tok.weight, std=0.02)  # small, since the output layer reuses these weights
        self.pos = nn.Parameter(torch.randn(cfg.context, cfg.dim) * 0.02)
        layer = nn.TransformerEncoderLayer(cfg.dim, cfg.heads, 4 * cfg.dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.dim)

    def hidden(self, ids: torch.Tensor) -> torch.Tensor:
        """(B, L) token ids -> (B, L, dim) causal hidden states."""
        L = ids.shape[1]
        mask = torch.triu(torch.full((L, L), float("-inf")), diagonal=1)
        return self.norm(self.blocks(self.tok(ids) + self.pos[:L], mask=mask, is_causal=True))

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        """Next-token logits (B, L, vocab)."""
        return self.hidden(ids) @ self.tok.weight.T

    def prompt(self, goal: str) -> list[int]:
        """<bos> goal <sep>: what the LM continues with a subgoal."""
        return [self.vocab.stoi[BOS]] + self.vocab.encode(goal) + [self.vocab.stoi[SEP]]

    def _word_mask(self, allowed: set[str] | None) -> torch.Tensor:
        """Additive logit mask: -inf on the special tokens a subgoal never contains and, if `allowed`
        is given, on every word outside it (<eos> stays allowed)."""
        mask = torch.zeros(len(self.vocab))
        if allowed is not None:
            mask[:] = float("-inf")
            mask[[self.vocab.stoi[w] for w in allowed if w in self.vocab.stoi] + [self.vocab.stoi[EOS]]] = 0.0
        mask[[self.vocab.stoi[t] for t in (PAD, BOS, SEP)]] = float("-inf")
        return mask

    @torch.no_grad()
    def sample(self, goal: str, n: int, rng: np.random.Generator, temperature: float = 1.0,
               allowed: set[str] | None = None) -> list[str]:
        """n subgoal samples from p_LLM(w | g), as text (may repeat; may be malformed). `allowed`
        restricts the words it may write (constrained decoding; <eos> is always allowed)."""
        self.eval()
        prompt = self.prompt(goal)
        ids = torch.tensor([prompt] * n)
        done = torch.zeros(n, dtype=torch.bool)
        gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
        mask = self._word_mask(allowed)
        while ids.shape[1] < self.cfg.context and not done.all():
            logits = self(ids)[:, -1] / temperature + mask
            probs = F.softmax(logits, dim=-1)
            nxt = torch.multinomial(probs, 1, generator=gen).squeeze(1)
            nxt = torch.where(done, torch.full_like(nxt, self.vocab.stoi[PAD]), nxt)
            done |= nxt == self.vocab.stoi[EOS]
            ids = torch.cat([ids, nxt[:, None]], dim=1)
        texts = [self.vocab.decode(row[len(prompt):].tolist()) for row in ids]
        return [t if finished else t + " " + BOS for t, finished in zip(texts, done.tolist())]  # unfinished: malformed

    @torch.no_grad()
    def most_likely(self, goal: str, k: int, allowed: set[str] | None = None,
                    accept: Callable[[str], bool] = lambda text: True, batch: int = 32,
                    max_expansions: int = 2048) -> tuple[list[tuple[str, float]], int]:
        """The k most likely subgoals under p_LLM(w | g) that `accept` takes, with their log-probabilities,
        best first; and how many texts `accept` rejected that are more likely than the k-th of those.

        Best-first search over prefixes: a prefix's log-probability only falls as it grows, so once k
        accepted texts score above every open prefix, no unexplored text can beat them: the answer is
        exact (unless `max_expansions` prefixes were expanded first). `batch` open prefixes are expanded
        per forward pass.
        """
        self.eval()
        prompt, mask, eos = self.prompt(goal), self._word_mask(allowed), self.vocab.stoi[EOS]
        frontier: list[tuple[float, list[int]]] = [(0.0, [])]    # heap of (-log p, prefix)
        found: list[tuple[str, float]] = []
        rejected: list[float] = []   # log-probabilities of the texts `accept` turned down
        expansions = 0
        while frontier and expansions < max_expansions:
            if len(found) >= k and -frontier[0][0] < found[k - 1][1]:
                break
            pops = [heapq.heappop(frontier) for _ in range(min(batch, len(frontier)))]
            pops = [(c, s) for c, s in pops if len(prompt) + len(s) < self.cfg.context]   # too long: dropped
            if not pops:
                continue
            expansions += len(pops)
            width = len(prompt) + max(len(s) for _, s in pops)
            ids = torch.tensor([prompt + s + [self.vocab.stoi[PAD]] * (width - len(prompt) - len(s)) for _, s in pops])
            last = torch.tensor([len(prompt) + len(s) - 1 for _, s in pops])
            logp = F.log_softmax(self(ids)[torch.arange(len(pops)), last] + mask, dim=-1)
            for (cost, prefix), row in zip(pops, logp):
                for token in torch.nonzero(torch.isfinite(row)).flatten().tolist():
                    score = -cost + float(row[token])
                    if token != eos:
                        heapq.heappush(frontier, (-score, prefix + [token]))
                    elif accept(text := self.vocab.decode(prefix)):
                        found.append((text, score))
                    else:
                        rejected.append(score)
            found.sort(key=lambda ts: -ts[1])
        floor = found[:k][-1][1] if found else float("-inf")
        return found[:k], sum(score > floor for score in rejected)

    @torch.no_grad()
    def encode_text(self, texts: list[str]) -> torch.Tensor:
        """The frozen text encoder l_enc: mean-pooled hidden states, (N, dim)."""
        self.eval()
        out = []
        for text in texts:
            ids = torch.tensor([[self.vocab.stoi[BOS]] + self.vocab.encode(text)])
            out.append(self.hidden(ids)[0, 1:].mean(0))
        return torch.stack(out)

    @torch.no_grad()
    def encode_summary(self, texts: list[str]) -> torch.Tensor:
        """The hidden state at <sep> after `<bos> text <sep>`, (N, dim): what the LM knows about a goal
        when it is about to write the next subgoal (which colour plays which role), which mean pooling
        blurs."""
        self.eval()
        return torch.stack([self.hidden(torch.tensor([self.prompt(text)]))[0, -1] for text in texts])

    @torch.no_grad()
    def encode_in_context(self, goal: str, subgoals: list[str], length: int = 12) -> torch.Tensor:
        """Each subgoal read after `<bos> goal <sep>`: its per-word hidden states, zero-padded to
        `length` words and flattened, (len(subgoals), length * dim).

        Per word, because pooling blurs the one word that matters (the three "place white block in
        <colour> bowl" candidates have pooled features with cosine similarity ~0.97, their states at
        the colour word ~0.2); after the goal, because causal attention then lets the state at a
        colour word see the goal, so it knows that colour's role there (base block, stacked on it).
        """
        self.eval()
        prompt = self.prompt(goal)
        seqs = [prompt + self.vocab.encode(w) for w in subgoals]
        if max(map(len, seqs)) - len(prompt) > length:
            raise ValueError(f"a subgoal has more than {length} words; raise `length`")
        width = max(map(len, seqs))
        ids = torch.tensor([s + [self.vocab.stoi[PAD]] * (width - len(s)) for s in seqs])
        h = self.hidden(ids)   # right padding cannot reach earlier positions through causal attention
        out = torch.zeros(len(seqs), length, self.cfg.dim)
        for i, s in enumerate(seqs):
            out[i, :len(s) - len(prompt)] = h[i, len(prompt):len(s)]
        return out.flatten(1)

    @torch.no_grad()
    def encode_tokens(self, texts: list[str], length: int = 12) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-word frozen hidden states for cross-attention: (N, length, dim) and a (N, length) valid mask.

        Pooling averages the colour words away; attention over the words keeps "red" and "blue" apart.
        """
        self.eval()
        states = torch.zeros(len(texts), length, self.cfg.dim)
        mask = torch.zeros(len(texts), length, dtype=torch.bool)
        for i, text in enumerate(texts):
            ids = [self.vocab.stoi[BOS]] + self.vocab.encode(text)
            if len(ids) - 1 > length:
                raise ValueError(f"{text!r} has {len(ids) - 1} words; the text encoder keeps {length}")
            states[i, :len(ids) - 1] = self.hidden(torch.tensor([ids]))[0, 1:]
            mask[i, :len(ids) - 1] = True
        return states, mask


def _batches(pairs, vocab: Vocabulary, context: int) -> tuple[torch.Tensor, torch.Tensor]:
    rows = []
    for goal, subgoal in pairs:
        ids = [vocab.stoi[BOS]] + vocab.encode(goal) + [vocab.stoi[SEP]] + vocab.encode(subgoal) + [vocab.stoi[EOS]]
        if len(ids) > context:
            raise ValueError(f"a training text has {len(ids)} tokens; raise the LM context ({context})")
        rows.append(ids + [vocab.stoi[PAD]] * (context - len(ids)))
    return torch.tensor(rows), torch.tensor([r.index(vocab.stoi[SEP]) for r in rows])


def train_language_model(cfg: LanguageModelConfig, minutes: float | None = None,
                         cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume / load) the LM on the subgoal corpus; the loss covers the subgoal tokens only."""
    pairs = corpus(cfg.train_tasks, cfg.seed)   # text only: cheap, and it fixes the vocabulary
    vocab = vocabulary(pairs)
    torch.manual_seed(cfg.seed)
    model = LanguageModel(cfg, vocab)

    def make_loss(_):
        ids, sep = _batches(pairs, vocab, cfg.context)
        positions = torch.arange(cfg.context - 1)

        def loss_fn(net, rng):
            idx = torch.from_numpy(rng.integers(0, len(ids), cfg.batch_size))
            x = ids[idx]
            logits = net(x[:, :-1])
            target = x[:, 1:].clone()
            target[positions[None] < sep[idx, None]] = -100   # predict the subgoal, not the goal
            target[target == vocab.stoi[PAD]] = -100
            return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target.reshape(-1), ignore_index=-100)
        return loss_fn

    identity = _identity(cfg, model)
    return train_resumable("language_model", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr, 0.0,
                           cfg.seed, minutes, cache, warm_start=MODEL.warm_start(identity))


def vocabulary(pairs: list[tuple[str, str]]) -> Vocabulary:
    """The words of a corpus of (goal, subgoal) pairs."""
    return Vocabulary.from_texts([t for pair in pairs for t in pair])


@functools.lru_cache(maxsize=4)
def corpus_vocabulary(train_tasks: int, seed: int = 0) -> Vocabulary:
    """The words of `corpus(train_tasks, seed)`, built once per process: each load of the released LM needs
    them, and sampling its 6,000 tasks takes seconds (its words are fixed by the domains' code)."""
    return vocabulary(corpus(train_tasks, seed))


def _identity(cfg: LanguageModelConfig, lm: LanguageModel) -> dict:
    """The config and the vocabulary (the corpus's words, so a changed domain language retrains the LM)."""
    return {**asdict(cfg), "vocab": lm.vocab.itos}


MODEL = TrainedModel(
    "language-model", "language_model", config=lambda env, scale: language_model_config(scale),
    build=lambda cfg: LanguageModel(cfg, corpus_vocabulary(cfg.train_tasks, cfg.seed)), identity=_identity,
    train=lambda cfg, minutes=None, workers=1, cache=None: train_language_model(cfg, minutes, cache),  # text: no workers
    record=time_record)


def load_released() -> LanguageModel:
    """The released full-scale LM (verified against the full preset and the corpus vocabulary)."""
    return MODEL.load_released()
