"""The subgoal classifier f_phi (paper section 2.1, appendices B.1, C.1): grounding the LM's proposals.

The LM proposes M candidate subgoals from the goal text alone (p_LLM(w | g), `task.proposer`). The classifier
f_phi(x_{i,1}, {w_j}, g) then picks one by looking at the current observation: trained with a
softmax cross-entropy over the M candidates, its logits estimate the log density ratios
log p(x | w_j, g) / p(x | g) up to a shared constant, so its argmax is the candidate under which
the observation is most likely (the density-ratio view, appendix B.1). Where a domain has them (`scene_targets`),
its image features may also learn, in training only, what the scene shows (`ClassifierConfig.aux_weight`).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.action.encoders import EncoderConfig, make_encoder
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.scene import calibrated
from hip_lite.core.training import TrainLog, TrainResult, train_resumable
from hip_lite.core.weights import fingerprint
from hip_lite.envs import EXTRA_SEED, domain_settings, extra_seen_tasks
from hip_lite.envs.base import words
from hip_lite.envs.datasets import OracleDataset, valid_next_steps
from hip_lite.task import scene_targets
from hip_lite.task.candidate_decoder import CandidateDecoder
from hip_lite.task.language import LanguageModel
from hip_lite.task.proposer import LMProposer
from hip_lite.visual import video_autoencoder
from hip_lite.visual.recovery_clips import RECOVERY_SEED, load_clips

CODE_VERSION = "subgoal-classifier-3"  # 2: goal <sep> summary state; 3: per-word candidate states in context


@dataclass(frozen=True)
class ClassifierConfig:
    env: str = "paint-block"
    train_tasks: int = 1000
    encoder: EncoderConfig = field(default_factory=lambda: EncoderConfig(kind="resnet"))
    hidden: tuple[int, ...] = (512, 256, 128)     # the paper's MLP
    steps: int = 2000
    batch_size: int = 64
    lr: float = 1e-3                                # the paper's AdamW settings
    weight_decay: float = 1e-6
    seed: int = 0
    readout: str = "mlp"      # how candidates meet the image: "mlp" (the paper's, `SubgoalClassifier`) or
                              # "decoder" (`CandidateDecoder`)
    mirror: bool = False      # also train on left-right / front-back mirror images (what is in a box survives)
    goal_context: bool = True  # read each candidate after the goal, and the goal's features (`TextFeatures`);
                               # False: the candidate alone and no goal, f_phi(x, w_j)
    extra_tasks: int = 0      # more seen tasks (seed `envs.EXTRA_SEED`) beside `train_tasks`
    aux_weight: float = 0.0   # > 0: f_phi also predicts what the scene shows (`scene_targets`), this weight on
                              # that loss beside the choice's
    pixel_tokens: bool = False  # decoder only: its image tokens also read the pixels through convolutions
                                # trained with it (`CandidateDecoder`), beside the frozen frame encoder's
    cycles: int = 1           # how many runs of `steps` it trains, each after the first starting from the last one's
                              # weights with a fresh optimiser, warm-up and cosine decay
    pixel_tokens_from: int = 1  # with pixel_tokens: the first cycle that has them; the cycles before train without
                                # (so a trained f_phi takes them on, its pixel convolutions starting at zero)
    grown_tasks: int = 0      # > 0: the cycles from `grown_from` on read this many extra seen tasks instead of
    grown_from: int = 1       # `extra_tasks` (a trained f_phi continues on D_classify grown to the paper's size),
    grown_recovery_tasks: int = 0   # and the rows of this many tasks' recovery clips (`visual.recovery_clips`),
    recovery_from: int = 0    # those from this cycle on (0: from `grown_from`)
    more_recovery_tasks: int = 0   # > 0: from cycle `more_recovery_from` on, this many tasks' recovery clips
    more_recovery_from: int = 1


# Fields added after the first f_phi releases: left out of the identity at these values (so those releases load).
_LATER_FIELDS = {"readout": "mlp", "mirror": False, "goal_context": True, "extra_tasks": 0, "aux_weight": 0.0,
                 "pixel_tokens": False, "cycles": 1, "pixel_tokens_from": 1, "grown_tasks": 0, "grown_from": 1,
                 "grown_recovery_tasks": 0, "recovery_from": 0, "more_recovery_tasks": 0, "more_recovery_from": 1}
# Options a later cycle takes on: the field naming its first cycle, and the values the cycles before it have.
_FROM_CYCLE = {"pixel_tokens_from": {"pixel_tokens": False, "pixel_tokens_from": 1},
               "grown_from": {"grown_tasks": 0, "grown_from": 1, "grown_recovery_tasks": 0, "recovery_from": 0},
               "recovery_from": {"grown_recovery_tasks": 0, "recovery_from": 0},
               "more_recovery_from": {"more_recovery_tasks": 0, "more_recovery_from": 1}}
# A single cycle (ci scale): every later cycle's option at its first cycle's value; pixel tokens, if any, from the start.
_ONE_CYCLE = {k: v for earlier in _FROM_CYCLE.values() for k, v in earlier.items() if k != "pixel_tokens"}


# The calibrated f_phi's steps with its scene targets. Paint-block's continues from its legacy release; their loss
# falls slowly at first (after 1,000 steps it chose no better). Object-arrange's decoder starts afresh (it reads
# the calibrated frame encoder) on 4x its legacy rows: 3,000 steps (its legacy release trained 6,000 on 1,000
# tasks) is a budget that fits a session, 12 passes over the rows; more cycles of it train longer.
SCENE_TARGET_STEPS = {"paint-block": 5000, "object-arrange": 3000}
# Object-arrange's loss was still falling at the end of those 3,000 steps (2.2 at 1,000, 1.6 at 3,000): more cycles
# of as many steps from their weights (`ClassifierConfig.cycles`) train on without retraining the first (loss 0.84
# after the second, 0.46 after the third, 0.30 after the fourth).
SCENE_TARGET_CYCLES = {"object-arrange": 5}
# From its fifth cycle object-arrange's f_phi also reads the pixels (`pixel_tokens`): the frozen frame encoder's
# tokens were trained to redraw frames, and the dirty target shows only as a few yellow pixels.
PIXEL_TOKENS_FROM = {"object-arrange": 5}
# Object-arrange's f_phi had learned its rows by heart after those five cycles (loss 0.16) and chose a valid first
# subgoal on 70 % of unseen tasks' first rows: a sixth cycle reads D_classify grown to 12,000 more seen tasks
# (`grown_tasks`: ~52,000 rows; the paper's D_classify has 82,000). Paint-block's had learned its rows by heart too
# (loss 0.10 after its 5,000 steps) and chose wrongly most often in the scenes a failed plan leaves, which no row of
# the oracle's shows: a second cycle reads the 6,000 seen tasks D_video grew by and the rows of 2,000 tasks' recovery
# clips (`visual.recovery_clips`). Object-arrange's sixth cycle chose no valid next step on 68 % of its choices after a
# failed plan (247 of 365): a seventh reads the rows of 2,000 tasks' recovery clips beside its grown rows.
# Per domain: (extra tasks, first cycle reading them, recovery clips' tasks, first cycle reading those (0: the same)).
GROWN = {"object-arrange": (12000, 6, 2000, 7), "paint-block": (6000, 2, 2000, 0)}
# Paint-block's second cycle chose as well as the oracle on its rows, but 113 of hip's 142 invalid choices came after
# a failed plan: a third reads twice the tasks' recovery clips. Per domain: (tasks, first cycle reading them).
MORE_RECOVERY = {"paint-block": (4000, 3)}


def classifier_config(env: str, scale: str, train_tasks: int | None = None) -> ClassifierConfig:
    """`full` (1000 train tasks, 2000 steps; the domain's settings: `envs.SETTINGS`) or `ci` (the ci dataset,
    100 steps of 32 rows: a third of the 150 x 64 it was, which learned no better on unseen rows)."""
    full = ClassifierConfig(env=env, **domain_settings(env).classifier)
    if calibrated(env):   # 4x the rows: the refit head's extra seen tasks (their dataset is generated once for both)
        full = replace(full, extra_tasks=extra_seen_tasks(env))
    if calibrated(env) and env in scene_targets.TARGETS:   # and what the scene shows, learned beside the choice
        full = replace(full, aux_weight=1.0, steps=SCENE_TARGET_STEPS[env], cycles=SCENE_TARGET_CYCLES.get(env, 1))
        if env in PIXEL_TOKENS_FROM:
            full = replace(full, pixel_tokens=True, pixel_tokens_from=PIXEL_TOKENS_FROM[env])
        if env in GROWN:
            grown_tasks, grown_from, recovery_tasks, recovery_from = GROWN[env]
            full = replace(full, cycles=max(full.cycles, grown_from, recovery_from), grown_tasks=grown_tasks,
                           grown_from=grown_from, grown_recovery_tasks=recovery_tasks, recovery_from=recovery_from)
        if env in MORE_RECOVERY:
            tasks, first = MORE_RECOVERY[env]
            full = replace(full, cycles=max(full.cycles, first), more_recovery_tasks=tasks, more_recovery_from=first)
    cfg = full if get_scale(scale).name == "full" else replace(full, train_tasks=get_scale(scale).train_tasks,
                                                                 steps=100, batch_size=32, extra_tasks=0, cycles=1,
                                                                 **_ONE_CYCLE)
    return cfg if train_tasks is None else replace(cfg, train_tasks=train_tasks)


class SubgoalClassifier(nn.Module):
    """f_phi: score each candidate by an MLP over [image features, goal features, candidate features].

    One shared scorer per candidate (rather than one MLP emitting M logits) makes f_phi indifferent
    to the order of the candidates and lets a mask drop missing ones (a proposer may return < M).
    Tried and dropped (no gain at 600 steps on paint-block, 0.653 and 0.666 against 0.659): the
    candidate's text attending over the image's spatial tokens, and a CLIP-style dot product
    between image and text projections added to the score.
    """

    def __init__(self, cfg: ClassifierConfig, goal_dim: int, candidate_dim: int):
        super().__init__()
        self.cfg = cfg
        self.image = make_encoder(cfg.encoder)
        dims = [cfg.encoder.feature_dim + goal_dim + candidate_dim, *cfg.hidden]
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.SiLU()]
        self.mlp = nn.Sequential(*layers, nn.Linear(dims[-1], 1))
        # what the scene shows, from the same image features (training only: `scene_targets`)
        self.scene = nn.Linear(cfg.encoder.feature_dim, scene_targets.count(cfg.env)) if cfg.aux_weight else None

    def forward(self, images: torch.Tensor, goal: torch.Tensor, candidates: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        """images (B,H,W,3) uint8, goal (B,dg), candidates (B,M,dc), mask (B,M) bool -> logits (B,M)."""
        return self.score(self.image(images), goal, candidates, mask)

    def with_scene(self, images, goal, candidates) -> tuple[torch.Tensor, torch.Tensor]:
        """(the logits, the scene targets' logits (B, count)): both from one pass over the images."""
        features = self.image(images)
        return self.score(features, goal, candidates), self.scene(features)

    def score(self, features: torch.Tensor, goal: torch.Tensor, candidates: torch.Tensor,
              mask: torch.Tensor | None = None) -> torch.Tensor:
        """`forward` from the image features (B, feature_dim)."""
        M = candidates.shape[1]
        joint = torch.cat([features[:, None].expand(-1, M, -1), goal[:, None].expand(-1, M, -1), candidates], dim=-1)
        logits = self.mlp(joint).squeeze(-1)
        return logits if mask is None else logits.masked_fill(~mask, float("-inf"))


READOUTS = ("mlp", "decoder")
TARGETS_READ_BY = {"mlp": "row", "decoder": "candidate"}   # which scene targets each readout can learn


def make_classifier(cfg: ClassifierConfig, goal_dim: int, candidate_dim: int) -> nn.Module:
    """The f_phi named by cfg.readout (the decoder reads the released video autoencoder of cfg.env);
    raises ValueError listing the valid readouts."""
    if cfg.readout not in READOUTS:
        raise ValueError(f"unknown readout {cfg.readout!r}; valid readouts: {', '.join(READOUTS)}")
    if cfg.aux_weight and scene_targets.targets_of(cfg.env).per != TARGETS_READ_BY[cfg.readout]:
        raise ValueError(f"{cfg.env}'s scene targets are per {scene_targets.targets_of(cfg.env).per}: the "
                         f"{cfg.readout} readout predicts targets per {TARGETS_READ_BY[cfg.readout]}")
    if cfg.readout == "mlp":
        return SubgoalClassifier(cfg, goal_dim, candidate_dim)
    autoencoder = video_autoencoder.load_released(cfg.env)   # the decoder
    return CandidateDecoder(cfg, goal_dim, candidate_dim, autoencoder.frame_encoder, 2 * autoencoder.cfg.width)


def mirrored(images: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    """Each (B,H,W,3) image flipped left-right and/or front-back, each with probability 1/2."""
    flip_w, flip_h = (torch.from_numpy(rng.random(len(images)) < 0.5)[:, None, None, None] for _ in range(2))
    images = torch.where(flip_w, images.flip(2), images)
    return torch.where(flip_h, images.flip(1), images)


class TextFeatures:
    """Frozen LM features, computed once and looked up by string:
    - a goal (goal_dim = 2 x LM dim): the mean-pooled hidden states (l_enc) beside the LM's summary
      state at <sep>;
    - a candidate (candidate_dim = 12 x LM dim): its per-word states read after the goal
      (`LanguageModel.encode_in_context`).

    Pooled candidate features were the bottleneck: with them f_phi reached 61% on unseen
    paint-block rows and chose among the three "place white block in <colour> bowl" candidates at
    chance, because their pooled features are nearly identical (cosine ~0.97).

    Without `goal_context` a candidate is read alone (`<bos> <sep> candidate`) and every goal's features are
    zeros: an f_phi that sees only the image and the candidate, which cannot tell one goal from another.
    """

    CANDIDATE_WORDS = 12

    def __init__(self, lm: LanguageModel, goal_context: bool = True):
        self.lm, self.goal_context, self.goals, self.pairs = lm, goal_context, {}, {}
        self.goal_dim, self.candidate_dim = 2 * lm.cfg.dim, self.CANDIDATE_WORDS * lm.cfg.dim

    @classmethod
    def of(cls, model: nn.Module, lm: LanguageModel) -> "TextFeatures":
        """The text features f_phi `model` was trained on."""
        return cls(lm, model.cfg.goal_context)

    def __call__(self, goals: list[str]) -> torch.Tensor:
        """(N, dim) goal features."""
        if not self.goal_context:
            return torch.zeros(len(goals), self.goal_dim)
        missing = [t for t in dict.fromkeys(goals) if t not in self.goals]
        if missing:
            feats = torch.cat([self.lm.encode_text(missing), self.lm.encode_summary(missing)], dim=1)
            self.goals.update(zip(missing, feats))
        return torch.stack([self.goals[t] for t in goals])

    def candidates(self, goals: list[str], candidates: list[list[str]]) -> torch.Tensor:
        """(N, M, dim) features of each goal's M candidates, read in the goal's context (if `goal_context`)."""
        if not self.goal_context:
            goals = [""] * len(goals)
        for goal, cands in zip(goals, candidates):
            missing = [w for w in dict.fromkeys(cands) if (goal, w) not in self.pairs]
            if missing:
                self.pairs.update(((goal, w), f) for w, f in zip(missing, self.lm.encode_in_context(goal, missing, self.CANDIDATE_WORDS)))
        return torch.stack([torch.stack([self.pairs[goal, w] for w in cands])
                            for goal, cands in zip(goals, candidates)])


def classify_tensors(data: OracleDataset, text: TextFeatures):
    """D_classify as tensors: images, goal features, candidate features, labels."""
    x1, goals, candidates, labels = data.classify()
    return torch.from_numpy(np.ascontiguousarray(x1)), text(goals), text.candidates(goals, candidates), \
        torch.from_numpy(labels)


def train_classifier(cfg: ClassifierConfig, lm: LanguageModel, minutes: float | None = None, workers: int = 1,
                     cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume / load) f_phi on D_classify of `cfg.train_tasks` seen tasks (and `extra_tasks` more),
    the LM frozen."""
    torch.manual_seed(cfg.seed)
    text = TextFeatures(lm, cfg.goal_context)
    model = make_classifier(cfg, text.goal_dim, text.candidate_dim)

    def make_loss(_):
        grown = cfg.cycles >= cfg.grown_from
        extra = cfg.grown_tasks if grown and cfg.grown_tasks else cfg.extra_tasks
        recovery = cfg.grown_recovery_tasks if cfg.cycles >= max(cfg.grown_from, cfg.recovery_from) else 0
        if cfg.more_recovery_tasks and cfg.cycles >= cfg.more_recovery_from:
            recovery = cfg.more_recovery_tasks
        sets = [(cfg.train_tasks, cfg.seed, False)] + ([(extra, EXTRA_SEED, False)] if extra else []) \
            + ([(recovery, RECOVERY_SEED, True)] if recovery else [])
        datasets = [load_clips(cfg.env, n, seed, from_recovery, workers, cache) for n, seed, from_recovery in sets]
        columns = zip(*(classify_tensors(d, text) for d in datasets))
        images, goal, cand, labels = (torch.cat(column) for column in columns)
        if cfg.aux_weight:
            scene, known = (torch.cat(column) for column in zip(*map(scene_targets.scene_targets, datasets)))

        def loss_fn(net, rng):
            idx = torch.from_numpy(rng.integers(0, len(labels), cfg.batch_size))
            x = mirrored(images[idx], rng) if cfg.mirror else images[idx]
            if not cfg.aux_weight:
                return F.cross_entropy(net(x, goal[idx], cand[idx]), labels[idx])
            logits, scene_logits = net.with_scene(x, goal[idx], cand[idx])
            shown = F.binary_cross_entropy_with_logits(scene_logits, scene[idx], reduction="none") * known[idx]
            return F.cross_entropy(logits, labels[idx]) + cfg.aux_weight * shown.sum() / known[idx].sum()
        return loss_fn

    identity = _identity(cfg, model, lm)
    warm_start = MODEL.warm_start(identity, cfg.env)
    if cfg.cycles > 1:
        warm_start = _after_cycle(warm_start, _cycles_before(cfg), lm, minutes, workers, cache)
    return train_resumable("subgoal_classifier", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr,
                           cfg.weight_decay, cfg.seed, minutes, cache, warm_start=_with_initial(model, warm_start))


def _cycles_before(cfg: ClassifierConfig) -> ClassifierConfig:
    """The config of the cycles before cfg's last: one cycle fewer, without the options that begin after them
    (`_FROM_CYCLE`: pixel tokens, the grown D_classify)."""
    before = replace(cfg, cycles=cfg.cycles - 1)
    for first_cycle, earlier in _FROM_CYCLE.items():
        if before.cycles < getattr(cfg, first_cycle):
            before = replace(before, **earlier)
    return before


def _after_cycle(released, before: ClassifierConfig, lm: LanguageModel, minutes, workers, cache):
    """The start of a later cycle: this run's release if there is one, else the weights the cycles `before` it end
    with (trained, or taken from the cache or their release), as initial weights of a run of its own whose training
    time counts theirs."""
    def start():
        warm = released()
        if warm is not None and not warm[1].start_only:   # not another scene's release: that would skip the cycles
            return warm
        result = train_classifier(before, lm, minutes, workers, cache)
        if not result.done:
            raise RuntimeError(f"f_phi's cycle {before.cycles} stopped before its end: rerun to continue it")
        return result.model.state_dict(), TrainLog(start_only=True, seconds_before=result.log.seconds[-1])
    return start


def _with_initial(model: nn.Module, warm_start):
    """A warm start whose weights may lack layers the model has (the scene head of an f_phi started from a
    release trained without it): those keep their initial values."""
    def start():
        warm = warm_start()
        return None if warm is None else ({**model.state_dict(), **warm[0]}, warm[1])
    return start


@torch.no_grad()
def choose(model: nn.Module, text: TextFeatures, obs: np.ndarray, goal: str,
           candidates: list[str]) -> tuple[int, np.ndarray]:
    """w* = argmax_j f_phi(x, {w_j}, g)_j for one observation; returns (index, softmax scores)."""
    model.eval()
    logits = model(torch.from_numpy(obs[None].copy()), text([goal]), text.candidates([goal], [candidates]))[0]
    return int(logits.argmax()), F.softmax(logits, -1).numpy()


@torch.no_grad()
def predict(model: nn.Module, text: TextFeatures, data: OracleDataset) -> np.ndarray:
    """f_phi's choice (a candidate index) for each of a dataset's (x_{i,1}, g, candidates) rows."""
    model.eval()
    images, goal, cand, _ = classify_tensors(data, text)
    return torch.cat([model(images[i:i + 256], goal[i:i + 256], cand[i:i + 256]).argmax(-1)
                      for i in range(0, len(images), 256)]).numpy()


def accuracy(model: nn.Module, text: TextFeatures, data: OracleDataset) -> float:
    """Subgoal-prediction accuracy on a dataset's (x_{i,1}, g, candidates, label) rows."""
    return float(np.mean(predict(model, text, data) == data.labels))


@torch.no_grad()
def scene_readings(model: nn.Module, text: TextFeatures, data: OracleDataset) -> dict:
    """How well f_phi's scene head (trained beside the choice: `ClassifierConfig.aux_weight`) reads each scene
    target on a dataset's rows: per target, its accuracy, how often it holds (the base rate) and the share of
    those it finds (recall), over the rows (or candidates) where it is known."""
    model.eval()
    images, goal, cand, _ = classify_tensors(data, text)
    scene = torch.cat([model.with_scene(images[i:i + 256], goal[i:i + 256], cand[i:i + 256])[1]
                       for i in range(0, len(images), 256)])
    targets, known = scene_targets.scene_targets(data)
    out = {}
    for k, name in enumerate(scene_targets.targets_of(data.config.env).names):
        held, said = targets[..., k][known[..., k] > 0] > 0, scene[..., k][known[..., k] > 0] > 0
        out[name] = {"accuracy": float((held == said).float().mean()), "base_rate": float(held.float().mean()),
                     "recall": float(said[held].float().mean()) if held.any() else None, "known": int(held.numel())}
    return out


def goal_pattern(goal: str, subgoal: str) -> tuple:
    """The subgoal with each word replaced by where it first occurs in the goal, e.g. object-arrange's
    "place <the goal's 2nd object> in blue box": all a rule that never sees the image can go by."""
    first: dict[str, int] = {}
    for i, w in enumerate(words(goal)):
        first.setdefault(w, i)
    return tuple(first.get(w, w) for w in words(subgoal))


def goal_order_accuracy(train: OracleDataset, test: OracleDataset) -> float:
    """Accuracy of an image-blind rule: on each test row choose the candidate whose `goal_pattern` was
    the right answer most often in `train`. An f_phi at this level has learned nothing from the image."""
    counts = Counter(goal_pattern(g, w) for g, w in zip(train.goals, train.subgoals))
    chosen = [max(range(len(cands)), key=lambda j: counts[goal_pattern(goal, cands[j])])
              for goal, cands in zip(test.goals, test.candidates)]
    return float(np.mean(np.array(chosen) == test.labels))


def task_starts(task_index) -> np.ndarray:
    """Per dataset row, whether it is its task's first (a task's rows are consecutive): the scene a closed
    loop's first plan starts from. (Here, not in `envs.datasets`, whose source is every dataset's cache key.)"""
    task_index = np.asarray(task_index)
    return np.r_[True, task_index[1:] != task_index[:-1]][:len(task_index)]


def evaluate_selection(model: nn.Module, text: TextFeatures, proposer: LMProposer, data: OracleDataset,
                       M: int, seed: int = 0, max_failures: int = 4) -> dict:
    """f_phi on held-out rows, two ways: with the dataset's candidates (accuracy) and with the LM's own
    proposals, as HiP runs (accuracy_lm; a row whose correct subgoal was not proposed counts as
    wrong); each also counting a choice right when the oracle accepts it as a valid next step
    (`accuracy_valid`, `accuracy_lm_valid`: another order of the plan, such as painting gray before green;
    `datasets.valid_next_steps`), the latter also on each task's first row alone (`first_rows_lm_valid`: the
    choice a closed loop's first plan carries out); plus the LM's coverage and malformed-sample rate, and the first few
    failures (choices that are not a valid next step)."""
    proposer.samples = proposer.malformed = 0
    covered, chosen_lm = [], []
    for i, (goal, truth) in enumerate(zip(data.goals, data.subgoals)):
        candidates = proposer.propose(goal, M, np.random.default_rng([seed, i]))
        j, _ = choose(model, text, data.frames[i, 0], goal, candidates)
        covered.append(truth in candidates)
        chosen_lm.append(candidates[j])
    chosen = [data.candidates[i][j] for i, j in enumerate(predict(model, text, data))]
    hits = np.array([w == truth for w, truth in zip(chosen_lm, data.subgoals)])
    valid = valid_next_steps(data, chosen)
    # a row where both ways chose the same subgoal has its verdict already: replay only the others
    differ = np.array([a != b for a, b in zip(chosen, chosen_lm)])
    to_check = [w if d else truth for w, d, truth in zip(chosen_lm, differ, data.subgoals)]
    valid_lm = np.where(differ, valid_next_steps(data, to_check), valid)
    first = task_starts(data.task_index)
    failures = [{"row": i, "chose": chosen_lm[i], "correct": data.subgoals[i]}
                for i in np.flatnonzero(~valid_lm)[:max_failures]]
    return {"accuracy": float(np.mean([w == t for w, t in zip(chosen, data.subgoals)])),
            "accuracy_lm": float(hits.mean()), "accuracy_valid": float(valid.mean()),
            "accuracy_lm_valid": float(valid_lm.mean()), "other_order_lm": int((valid_lm & ~hits).sum()),
            "first_rows_lm_valid": float(valid_lm[first].mean()), "first_rows": int(first.sum()),
            "coverage": float(np.mean(covered)), "malformed_rate": proposer.malformed / max(proposer.samples, 1),
            "rows": len(data), "failures": failures, "errors": int((~valid_lm).sum())}


def _identity(cfg: ClassifierConfig, model: nn.Module, lm: LanguageModel) -> dict:
    """f_phi's identity includes the exact LM whose features it reads (its weights' fingerprint), and
    for the decoder the frame encoder it reads."""
    own = {k: v for k, v in asdict(cfg).items() if k not in _LATER_FIELDS or v != _LATER_FIELDS[k]}
    reads = {"frame_encoder": fingerprint(model.frames)} if isinstance(model, CandidateDecoder) else {}
    return {**own, **reads, "text_encoder": asdict(lm.cfg), "text_encoder_weights": fingerprint(lm),
            "text_features": "goal: mean-pooled + <sep> summary; candidates: per-word states read after the goal", "vocab": lm.vocab.itos}


def _build(cfg: ClassifierConfig, lm: LanguageModel) -> nn.Module:
    text = TextFeatures(lm)
    return make_classifier(cfg, text.goal_dim, text.candidate_dim)


MODEL = TrainedModel("subgoal-classifier", "subgoal_classifier-{env}", config=classifier_config, build=_build,
                     identity=_identity, train=train_classifier)


def load_released(env: str, lm: LanguageModel) -> nn.Module:
    """The released full-scale f_phi for `env`, which reads the released LM's text features."""
    return MODEL.load_released(env, lm)
