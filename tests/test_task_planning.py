from dataclasses import replace

import numpy as np
import pytest
import torch

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.envs import DOMAINS, get_domain
from hip_lite.envs.base import words
from hip_lite.envs.datasets import DatasetConfig, OracleDataset, load_dataset
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.paint_block import COLORS
from hip_lite.envs.robot import actions_from_states
from hip_lite.task import language, proposer, scene_targets
from hip_lite.task import subgoal_classifier as tp
from hip_lite.visual import grounding_refit


@pytest.fixture(scope="module")
def small_lm_run(tmp_path_factory):
    """A few seconds of training a tiny LM: enough to see its loss fall."""
    cfg = replace(language.language_model_config("ci"), train_tasks=16, steps=150, layers=1, dim=32)
    return language.train_language_model(cfg, cache=ArtifactCache(tmp_path_factory.mktemp("lm")))


@pytest.fixture(scope="module")
def small_lm():
    """The released LM: the proposer and search tests need one that has learned the goal language."""
    return language.load_released()


def test_vocabulary_rejects_unknown_words():
    vocab = language.Vocabulary.from_texts(["place red block in brown box"])
    assert vocab.decode(vocab.encode("place red block")) == "place red block"
    assert vocab.decode(vocab.encode("place red") + [vocab.stoi[language.SEP]]) == "place red <sep>"
    with pytest.raises(ValueError, match="'teleport'"):
        vocab.encode("teleport red block")


def test_corpus_is_text_from_seen_train_tasks_of_every_domain():
    pairs = language.corpus(20)
    assert len(pairs) >= 3 * 60 and all(isinstance(g, str) and isinstance(w, str) for g, w in pairs)
    parsed = {name: 0 for name in DOMAINS}
    for goal, subgoal in pairs:
        for name in DOMAINS:   # each pair parses in exactly one domain's grammar
            try:
                get_domain(name).parse_goal(goal)
            except ValueError:
                continue
            get_domain(name).parse_subgoal(subgoal)
            parsed[name] += 1
    assert sum(parsed.values()) == len(pairs) and all(parsed.values()), parsed


def test_lm_training_lowers_the_loss(small_lm_run):
    log = small_lm_run.log
    assert small_lm_run.done and log.smoothed(10)[-1] < 0.5 * log.smoothed(10)[0]


@pytest.mark.parametrize("decoding", ["top", "sample"])
def test_proposer_returns_distinct_well_formed_subgoals_deterministically(small_lm, paint_block, decoding):
    lm_proposer = proposer.LMProposer(small_lm, "paint-block", decoding=decoding)
    goal = paint_block.goal_text(paint_block.sample_tasks("unseen", 1, 0)[0])
    first = lm_proposer.propose(goal, 6, np.random.default_rng(3))
    assert first == lm_proposer.propose(goal, 6, np.random.default_rng(3))
    assert 3 <= len(first) == len(set(first)) <= 6
    for w in first:
        paint_block.parse_subgoal(w)             # raises on a malformed one
    # every text of both calls is counted: a first round of 4 x M samples each, or the found and the rejected
    assert lm_proposer.samples >= 2 * (4 * 6 if decoding == "sample" else len(first))
    allowed = set(words(goal)) | set(paint_block.subgoal_words)
    assert all(set(words(w)) <= allowed for w in first)   # copy-constrained decoding


def test_proposer_counts_what_the_search_turned_down_as_malformed(small_lm, paint_block):
    lm_proposer = proposer.LMProposer(small_lm, "paint-block")
    goal = paint_block.goal_text(paint_block.sample_tasks("unseen", 1, 0)[0])
    lm_proposer.propose(goal, 6, np.random.default_rng(0))
    found, rejected = small_lm.most_likely(goal, 6, lm_proposer.allowed_words(goal),
                                           accept=lambda w: lm_proposer.acceptable(goal, w))
    assert (lm_proposer.samples, lm_proposer.malformed) == (len(found) + rejected, rejected)


def test_most_likely_is_the_exact_top_k(small_lm):
    """Best-first search against brute force: every text of up to 5 words over a 3-word vocabulary."""
    goal, allowed = "move kettle, turn on light, open microwave, and open left drawer", ["turn", "on", "light"]
    texts = [[]]
    for _ in range(5):
        texts += [t + [w] for t in texts if len(t) == max(map(len, texts)) for w in allowed]
    mask = small_lm._word_mask(set(allowed))
    prompt, eos = small_lm.prompt(goal), small_lm.vocab.stoi[language.EOS]

    seqs = [prompt + [small_lm.vocab.stoi[w] for w in text] + [eos] for text in texts]
    width = max(map(len, seqs))
    batch = torch.tensor([ids + [eos] * (width - len(ids)) for ids in seqs])   # causal: padding after a text cannot change it
    with torch.no_grad():
        logp = torch.log_softmax(small_lm(batch[:, :-1]) + mask, -1)
    scores = [sum(float(logp[j, i - 1, ids[i]]) for i in range(len(prompt), len(ids))) for j, ids in enumerate(seqs)]
    brute = sorted(zip((" ".join(t) for t in texts), scores), key=lambda ts: -ts[1])[:4]
    assert brute[0][0] == "turn on light"   # the LM has learned the one real subgoal here
    found, rejected = small_lm.most_likely(goal, 4, set(allowed))
    assert rejected == 0 and all(len(words(t)) <= 5 for t, _ in found)
    assert [t for t, _ in found] == [t for t, _ in brute]
    assert np.allclose([s for _, s in found], [s for _, s in brute], atol=1e-4)
    rest, rejected = small_lm.most_likely(goal, 3, set(allowed), accept=lambda t: t != brute[0][0])
    assert [t for t, _ in rest] == [t for t, _ in brute[1:4]] and rejected == 1   # what `accept` turns down


def test_copied_phrases_must_be_phrases_of_the_goal():
    goal, grammar = "place blue ball, olive gadget, black ball, and soccer ball in brown box", get_domain("object-arrange").subgoal_words
    assert proposer.copies_goal_phrases(goal, "place black ball in blue box", grammar)
    assert proposer.copies_goal_phrases(goal, "place olive gadget in brown box", grammar)
    assert not proposer.copies_goal_phrases(goal, "place black gadget in blue box", grammar)   # spliced from two names
    assert not proposer.copies_goal_phrases("move kettle, turn on light", "turn on kettle", ())


def test_constrained_sampling_writes_only_allowed_words(small_lm, paint_block):
    goal = paint_block.goal_text(paint_block.sample_tasks("unseen", 1, 0)[0])
    samples = small_lm.sample(goal, 16, np.random.default_rng(0), allowed={"place", "red", "block"})
    assert all(set(words(w)) <= {"place", "red", "block", "<bos>"} for w in samples)
    free = small_lm.sample(goal, 16, np.random.default_rng(0))
    assert any(not set(words(w)) <= {"place", "red", "block", "<bos>"} for w in free)


def test_text_encoder_features(small_lm):
    feats = tp.TextFeatures(small_lm)(["place red block in brown box", "place white block in red bowl"])
    assert feats.shape == (2, 2 * small_lm.cfg.dim) and not torch.allclose(feats[0], feats[1])
    goal = "in brown box, place red block on blue block and place green block right of them"
    swapped = "in brown box, place blue block on red block and place green block right of them"
    mean_only = small_lm.encode_text([goal, swapped])
    summary = small_lm.encode_summary([goal, swapped])
    assert summary.shape == mean_only.shape and not torch.allclose(summary[0], summary[1])


def test_text_features_without_the_goal_read_the_candidate_alone(small_lm):
    goals = ["place red block in brown box", "place white block in red bowl"]
    w = ["place red block in brown box"]
    with_goal, alone = tp.TextFeatures(small_lm), tp.TextFeatures(small_lm, goal_context=False)
    assert not torch.allclose(*with_goal.candidates(goals, [w, w])[:, 0])    # the same words read after two goals
    assert torch.equal(*alone.candidates(goals, [w, w])[:, 0])               # the same words alone
    assert torch.equal(alone(goals), torch.zeros(2, alone.goal_dim))
    model = tp.make_classifier(replace(tp.classifier_config("paint-block", "ci"), goal_context=False),
                               alone.goal_dim, alone.candidate_dim)
    assert not tp.TextFeatures.of(model, small_lm).goal_context     # what a planner reads it with


@pytest.mark.parametrize("kind,readout,pixel_tokens", [("resnet", "mlp", False), ("vit", "mlp", False),
                                                       ("resnet", "decoder", False), ("resnet", "decoder", True)])
def test_classifier_shapes_masking_and_order_equivariance(kind, readout, pixel_tokens):
    torch.manual_seed(0)
    encoder = replace(tp.ClassifierConfig().encoder, width=8, kind=kind)
    cfg = replace(tp.classifier_config("paint-block", "ci"), encoder=encoder, readout=readout, pixel_tokens=pixel_tokens,
                  aux_weight=0.0)   # paint-block's scene targets are per row, which the decoder does not predict
    model = tp.make_classifier(cfg, goal_dim=16, candidate_dim=24).eval()
    images = torch.randint(0, 255, (3, 48, 64, 3), dtype=torch.uint8)
    goal, cands = torch.randn(3, 16), torch.randn(3, 6, 24)
    logits = model(images, goal, cands)
    assert logits.shape == (3, 6)
    mask = torch.ones(3, 6, dtype=torch.bool)
    mask[:, 4:] = False
    masked = model(images, goal, cands, mask)
    # a masked candidate is absent: the others score as if only they had been proposed
    assert torch.isinf(masked[:, 4:]).all() and torch.allclose(masked[:, :4], model(images, goal, cands[:, :4]), atol=1e-5)
    perm = torch.tensor([5, 3, 1, 0, 2, 4])
    assert torch.allclose(model(images, goal, cands[:, perm]), logits[:, perm], atol=1e-5)


def test_coverage_counts_the_correct_subgoal(paint_block, tmp_path):
    class Perfect(proposer.SubgoalProposer):
        def propose(self, goal, M, rng):
            return paint_block.candidate_subgoals(goal)[:M]

    class Blind(proposer.SubgoalProposer):
        def propose(self, goal, M, rng):
            return ["place white block in red bowl"]

    data = load_dataset("paint-block", 2, cache=ArtifactCache(tmp_path))
    assert proposer.coverage(Perfect(), data, 6, np.random.default_rng(0)) == 1.0
    assert proposer.coverage(Blind(), data, 6, np.random.default_rng(0)) < 0.5


def test_candidates_read_in_context_of_the_goal(small_lm):
    goal = "in brown box, stack red block on blue block and place green block left of them"
    swapped = "in brown box, stack blue block on red block and place green block left of them"
    w = "place white block in red bowl"
    alone = small_lm.encode_in_context(goal, [w])
    batched = small_lm.encode_in_context(goal, [w, "place green block left of blue block"])
    assert alone.shape == (1, 12 * small_lm.cfg.dim) and torch.allclose(alone[0], batched[0], atol=1e-5)
    assert not torch.allclose(alone, small_lm.encode_in_context(swapped, [w]))   # the role changed


def test_unknown_readout_is_named():
    with pytest.raises(ValueError, match="decoder"):
        tp.make_classifier(replace(tp.ClassifierConfig(), readout="lstm"), 16, 24)


def test_later_config_fields_leave_older_identities_alone(monkeypatch, small_lm):
    monkeypatch.setenv("HIP_LITE_SCENE", "legacy")      # the first releases' scene
    cfg = tp.classifier_config("paint-block", "full")
    plain = tp._identity(cfg, tp.make_classifier(cfg, 4, 4), small_lm)
    assert "readout" not in plain and "mirror" not in plain      # the released paint-block f_phi still loads
    assert "extra_tasks" not in plain and "aux_weight" not in plain and "pixel_tokens" not in plain
    cfg = tp.classifier_config("object-arrange", "full")
    oa = tp._identity(cfg, tp.make_classifier(cfg, 4, 4), small_lm)
    assert oa["readout"] == "decoder" and oa["mirror"] is True and "frame_encoder" in oa


def test_a_later_cycle_starts_from_the_weights_the_cycle_before_ends_with(monkeypatch, small_lm):
    from hip_lite.core.training import TrainLog, TrainResult
    cfg = replace(tp.classifier_config("paint-block", "ci"), cycles=2)
    started = []

    def train_resumable(name, identity, code, model, make_loss, steps, *args, warm_start=None, **kwargs):
        cycle = identity.get("cycles", 1)
        started.append((cycle, warm_start()))     # the start of a later cycle trains the ones before it
        for p in model.parameters():              # each cycle leaves its mark on the weights
            p.data.fill_(float(cycle))
        return TrainResult(model, TrainLog([steps - 1], [0.0], [60.0 * cycle]), True)
    monkeypatch.setattr(tp, "train_resumable", train_resumable)
    tp.train_classifier(cfg, small_lm)
    assert [cycle for cycle, _ in started] == [1, 2] and started[0][1] is None
    state, log = started[1][1]
    names = [n for n, _ in tp.make_classifier(cfg, 4, 4).named_parameters()]
    assert log.start_only and all(bool((state[n] == 1).all()) for n in names)   # cycle 2 begins where 1 ended
    assert log.seconds_before == 60.0                                           # and its time counts cycle 1's
    # this cycle's own release, where there is one, is taken as it is: nothing before it trains again
    release = ({n: torch.zeros(1) for n in names}, TrainLog([29], [0.0], [0.0]))
    monkeypatch.setattr(type(tp.MODEL), "warm_start", lambda self, identity, env=None:
                        (lambda: release if identity.get("cycles") == 2 else None))
    started.clear()
    tp.train_classifier(cfg, small_lm)
    assert [cycle for cycle, _ in started] == [2] and started[0][1][1].steps == [29]


def test_pixel_tokens_from_a_later_cycle_join_a_trained_decoder_without_changing_its_choices(monkeypatch, small_lm):
    from hip_lite.core.training import TrainLog, TrainResult
    cfg = replace(tp.classifier_config("paint-block", "ci"), readout="decoder", cycles=2, pixel_tokens=True,
                  pixel_tokens_from=2, aux_weight=0.0)
    started, trained = [], {}

    def train_resumable(name, identity, code, model, make_loss, steps, *args, warm_start=None, **kwargs):
        cycle = identity.get("cycles", 1)
        warm = warm_start()                            # a later cycle's start trains the cycles before it
        started.append((cycle, identity.get("pixel_tokens", False)))
        if warm is not None:
            model.load_state_dict(warm[0])
        else:                                          # cycle 1 "trains": its weights move off their start
            torch.manual_seed(1)
            for n, p in model.named_parameters():
                if p.requires_grad:
                    p.data.add_(0.1 * torch.randn_like(p))
        trained[cycle] = model
        return TrainResult(model, TrainLog([steps - 1], [0.0], [60.0 * cycle]), True)
    monkeypatch.setattr(tp, "train_resumable", train_resumable)
    tp.train_classifier(cfg, small_lm)
    assert started == [(1, False), (2, True)]      # cycle 1 is the plain decoder
    plain, with_pixels = trained[1], trained[2]
    assert plain.pixels is None and with_pixels.pixels is not None
    images = torch.randint(0, 255, (3, 48, 64, 3), dtype=torch.uint8)
    text = tp.TextFeatures(small_lm)
    goal, cand = torch.randn(3, text.goal_dim), torch.randn(3, 4, text.candidate_dim)
    with torch.no_grad():     # the pixel branch starts at zero: cycle 2 begins with cycle 1's scores
        assert torch.allclose(plain(images, goal, cand), with_pixels(images, goal, cand), atol=1e-6)
    assert tp._cycles_before(replace(cfg, cycles=3)).pixel_tokens          # cycle 2 already had them


def _data_of_each_cycle(monkeypatch, small_lm, cfg) -> list[tuple[int, int, list]]:
    """(cycle, its recovery tasks, the (tasks, seed, recovery) sets it loads) for each cycle `cfg` trains."""
    from hip_lite.core.training import TrainLog, TrainResult
    loaded, cycles = [], []

    class Loaded(Exception):
        pass

    def classify_tensors(data, text):
        raise Loaded               # every set of the cycle's data is chosen by now

    def train_resumable(name, identity, code, model, make_loss, steps, *args, warm_start=None, **kwargs):
        warm_start()               # trains the cycles before this one first
        loaded.clear()
        with pytest.raises(Loaded):
            make_loss(None)
        cycles.append((identity.get("cycles", 1), identity.get("grown_recovery_tasks", 0), list(loaded)))
        return TrainResult(model, TrainLog([steps - 1], [0.0], [60.0]), True)
    monkeypatch.setattr(tp, "load_clips", lambda env, n, seed, recovery, *args: loaded.append((n, seed, recovery)))
    monkeypatch.setattr(tp, "classify_tensors", classify_tensors)
    monkeypatch.setattr(tp, "train_resumable", train_resumable)
    tp.train_classifier(cfg, small_lm)
    return cycles


def test_a_grown_cycle_reads_more_tasks_while_the_cycles_before_it_stay_as_released(monkeypatch, small_lm):
    cfg = replace(tp.classifier_config("paint-block", "ci"), cycles=3, extra_tasks=2, grown_tasks=5, grown_from=3,
                  grown_recovery_tasks=4)
    n, extra, own = cfg.train_tasks, (tp.EXTRA_SEED, False), (0, False)
    before = [(n, *own), (2, *extra)]
    assert _data_of_each_cycle(monkeypatch, small_lm, cfg) == \
        [(1, 0, before), (2, 0, before), (3, 4, [(n, *own), (5, *extra), (4, tp.RECOVERY_SEED, True)])]


def test_recovery_rows_may_begin_a_cycle_after_the_grown_rows(monkeypatch, small_lm):
    cfg = replace(tp.classifier_config("paint-block", "ci"), cycles=3, extra_tasks=2, grown_tasks=5, grown_from=2,
                  grown_recovery_tasks=4, recovery_from=3)
    n, own, grown = cfg.train_tasks, (0, False), (5, tp.EXTRA_SEED, False)
    assert _data_of_each_cycle(monkeypatch, small_lm, cfg) == \
        [(1, 0, [(n, *own), (2, tp.EXTRA_SEED, False)]), (2, 0, [(n, *own), grown]),
         (3, 4, [(n, *own), grown, (4, tp.RECOVERY_SEED, True)])]


def test_a_later_cycle_may_read_more_recovery_rows_while_the_one_before_stays_as_released(monkeypatch, small_lm):
    cfg = replace(tp.classifier_config("paint-block", "ci"), cycles=3, extra_tasks=2, grown_tasks=5, grown_from=2,
                  grown_recovery_tasks=4, more_recovery_tasks=7, more_recovery_from=3)
    n, own, grown = cfg.train_tasks, (0, False), (5, tp.EXTRA_SEED, False)
    assert _data_of_each_cycle(monkeypatch, small_lm, cfg) == \
        [(1, 0, [(n, *own), (2, tp.EXTRA_SEED, False)]), (2, 4, [(n, *own), grown, (4, tp.RECOVERY_SEED, True)]),
         (3, 4, [(n, *own), grown, (7, tp.RECOVERY_SEED, True)])]


def test_the_calibrated_object_arrange_f_phi_grows_from_its_five_cycles_then_reads_recovery_rows(monkeypatch):
    monkeypatch.setenv("HIP_LITE_SCENE", "calibrated")
    cfg = tp.classifier_config("object-arrange", "full")
    tasks, first, recovery, recovery_from = tp.GROWN["object-arrange"]
    assert (cfg.cycles, cfg.grown_tasks, cfg.grown_from) == (recovery_from, tasks, first) and recovery_from > first
    assert (cfg.grown_recovery_tasks, cfg.recovery_from) == (recovery, recovery_from) and recovery > 0
    grown = tp._cycles_before(cfg)       # the released sixth cycle: grown rows, no recovery rows
    assert grown == replace(cfg, cycles=first, grown_recovery_tasks=0, recovery_from=0)
    before = tp._cycles_before(grown)    # the five cycles it continues: pixel tokens, no grown data
    assert before.cycles == tp.SCENE_TARGET_CYCLES["object-arrange"] == first - 1
    assert before.grown_tasks == 0 and before.pixel_tokens and before.extra_tasks == cfg.extra_tasks
    ci = tp.classifier_config("object-arrange", "ci")
    assert (ci.grown_tasks, ci.grown_recovery_tasks, ci.recovery_from) == (0, 0, 0)


def test_the_calibrated_paint_block_f_phi_grows_from_its_release_with_recovery_rows_then_more(monkeypatch):
    monkeypatch.setenv("HIP_LITE_SCENE", "calibrated")
    cfg = tp.classifier_config("paint-block", "full")
    more, third = tp.MORE_RECOVERY["paint-block"]
    assert (cfg.cycles, cfg.more_recovery_tasks, cfg.more_recovery_from) == (third, more, third)
    cfg = tp._cycles_before(cfg)         # the second cycle, as released: its 2,000 tasks' recovery rows
    assert (cfg.more_recovery_tasks, cfg.more_recovery_from) == (0, 1)
    tasks, first, recovery, recovery_from = tp.GROWN["paint-block"]
    assert (cfg.cycles, cfg.grown_tasks, cfg.grown_from, cfg.grown_recovery_tasks) == (first, tasks, first, recovery)
    assert recovery > 0 and recovery_from == 0 and more > recovery   # read from the grown cycle on
    before = tp._cycles_before(cfg)      # the released single cycle: no grown data, no recovery rows
    assert (before.cycles, before.grown_tasks, before.grown_recovery_tasks) == (1, 0, 0)
    assert before == replace(cfg, cycles=1, grown_tasks=0, grown_from=1, grown_recovery_tasks=0)
    ci = tp.classifier_config("paint-block", "ci")
    assert (ci.cycles, ci.grown_tasks, ci.grown_recovery_tasks, ci.more_recovery_tasks) == (1, 0, 0, 0)


def test_the_calibrated_f_phi_reads_the_refit_heads_extra_tasks(monkeypatch):
    monkeypatch.setenv("HIP_LITE_SCENE", "calibrated")
    extra = tp.classifier_config("paint-block", "full").extra_tasks
    assert extra == grounding_refit.refit_config("paint-block", "full")["train"][1][0] > 0   # one dataset for both
    assert tp.classifier_config("paint-block", "ci").extra_tasks == 0


def test_the_calibrated_paint_block_f_phi_learns_the_scene_targets(monkeypatch):
    monkeypatch.setenv("HIP_LITE_SCENE", "calibrated")
    cfg = tp.classifier_config("paint-block", "full")
    assert cfg.aux_weight > 0 and cfg.steps == tp.SCENE_TARGET_STEPS["paint-block"]
    arrange_cfg = tp.classifier_config("object-arrange", "full")     # per candidate: the decoder reads them
    assert arrange_cfg.aux_weight > 0 and arrange_cfg.readout == "decoder"
    model = tp.make_classifier(cfg, 4, 4)
    assert model.scene.out_features == scene_targets.count("paint-block")
    # a start from a release trained without the scene head keeps the head's initial weights
    plain = {k: v for k, v in model.state_dict().items() if not k.startswith("scene.")}
    state, _ = tp._with_initial(model, lambda: (plain, None))()
    assert set(state) == set(model.state_dict()) and torch.equal(state["scene.weight"], model.scene.weight)
    with pytest.raises(ValueError, match="per row"):
        tp.make_classifier(replace(cfg, readout="decoder"), 4, 4)
    with pytest.raises(ValueError, match="per candidate"):
        tp.make_classifier(replace(arrange_cfg, readout="mlp"), 4, 4)


@pytest.mark.parametrize("env", ["paint-block", "object-arrange"])
def test_the_calibrated_release_has_its_scene_head(monkeypatch, env):
    """The released calibrated f_phi matches its config (the scene head included), so the planner loads it."""
    monkeypatch.setenv("HIP_LITE_SCENE", "calibrated")
    model = tp.load_released(env, language.load_released())
    head = model.scene if env == "paint-block" else model.scene[-1]
    assert model.cfg.aux_weight > 0 and head.out_features == scene_targets.count(env)


def _plan_rows(domain, tasks) -> OracleDataset:
    """D_classify's rows of `tasks` without frames: each task's plan, every candidate a text-only planner names."""
    goals, subgoals, index = [], [], []
    for i, task in enumerate(tasks):
        plan = domain.plan_of(task)
        goals += [domain.goal_text(task)] * len(plan)
        subgoals += plan
        index += [i] * len(plan)
    n = len(subgoals)
    candidates = [list(dict.fromkeys(domain.candidate_subgoals(g))) for g in goals]
    return OracleDataset(DatasetConfig(domain.name, len(tasks)), np.zeros((n, 1, 2, 2, 3), np.uint8),
                         np.zeros((n, 1, 7), np.float32), subgoals, goals, np.array(index), candidates,
                         np.zeros(n), 0.0)


def test_scene_targets_are_what_the_simulator_shows(paint_block):
    """Row by row, the targets read off the subgoals agree with the blocks and bowls of the replayed scene."""
    tasks = paint_block.sample_tasks("seen", 8, 3)
    assert any(any(t.needs_paint) for t in tasks) and not all(all(t.needs_paint) for t in tasks)
    rows = _plan_rows(paint_block, tasks)
    subgoals, index = rows.subgoals, rows.task_index
    targets, known = scene_targets.scene_targets(rows)
    colors = list(COLORS)
    with paint_block.make_env() as env:
        for i, subgoal in enumerate(subgoals):
            if i == 0 or index[i] != index[i - 1]:
                env.reset(tasks[index[i]])
            blocks, bowls = set(env.block_color.values()), set(env.bowls.values())
            assert [bool(t) for t in targets[i, :len(colors)]] == [c in blocks for c in colors], subgoal
            assert all(bool(targets[i, len(colors) + k]) == (c in bowls)
                       for k, c in enumerate(colors) if known[i, len(colors) + k]), subgoal
            assert known[i, len(colors):].sum() == 3       # the goal's three colours
            env.execute(actions_from_states(oracle_states(env, subgoal, FRAMES_PER_SUBGOAL)), render=False)
    with pytest.raises(ValueError, match="paint-block"):
        scene_targets.count("kitchen-tasks")


def test_object_arrange_scene_targets_are_what_the_simulator_shows(arrange):
    """Row by row and candidate by candidate, "in the brown box" and "dirty" read off the subgoals agree with the
    replayed scene."""
    tasks = arrange.sample_tasks("seen", 6, 3)
    assert any(t.preplaced for t in tasks)
    rows = _plan_rows(arrange, tasks)
    targets, known = scene_targets.scene_targets(rows)
    assert targets.shape == (len(rows), len(rows.candidates[0]), scene_targets.count("object-arrange"))
    assert bool(known.all()) and targets[..., 0].any() and targets[..., 1].any()
    with arrange.make_env() as env:
        for i, subgoal in enumerate(rows.subgoals):
            if i == 0 or rows.task_index[i] != rows.task_index[i - 1]:
                env.reset(tasks[rows.task_index[i]])
            for j, candidate in enumerate(rows.candidates[i]):
                name = arrange.parse_subgoal(candidate)[0]
                assert [bool(t) for t in targets[i, j]] == [env.resting_in(name, "brown"), name in env.dirty], \
                    (subgoal, candidate)
            env.execute(actions_from_states(oracle_states(env, subgoal, FRAMES_PER_SUBGOAL)), render=False)


def test_scene_readings_score_the_scene_head_against_the_targets(arrange):
    """A head that says the truth reads every target; one that always says no finds none of those that hold."""
    rows = _plan_rows(arrange, arrange.sample_tasks("seen", 6, 3))
    truth, _ = scene_targets.scene_targets(rows)

    class Head(torch.nn.Module):
        def __init__(self, says):
            super().__init__()
            self.says, self.seen = says, 0

        def with_scene(self, images, goal, candidates):
            scene = self.says[self.seen:self.seen + len(images)]
            self.seen += len(images)
            return torch.zeros(candidates.shape[:2]), scene

    text = lambda goals: torch.zeros(len(goals), 1)
    text.candidates = lambda goals, candidates: torch.zeros(len(goals), len(candidates[0]), 1)
    right = tp.scene_readings(Head(2 * truth - 1), text, rows)
    never = tp.scene_readings(Head(-torch.ones_like(truth)), text, rows)
    assert set(right) == {"in the brown box", "still dirty"}
    for name, reading in right.items():
        assert reading["accuracy"] == reading["recall"] == 1.0 and 0 < reading["base_rate"] < 1
        assert never[name]["recall"] == 0.0
        assert never[name]["accuracy"] == pytest.approx(1 - reading["base_rate"])


@pytest.mark.parametrize("pixel_tokens", [False, True])
def test_decoder_keeps_its_pretrained_frame_encoder_frozen(pixel_tokens):
    cfg = replace(tp.classifier_config("paint-block", "ci"), readout="decoder", pixel_tokens=pixel_tokens, aux_weight=0.0)
    model = tp.make_classifier(cfg, 16, 24)
    before = {k: v.clone() for k, v in model.frames.state_dict().items()}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    images = torch.randint(0, 255, (4, 48, 64, 3), dtype=torch.uint8)
    model(images, torch.randn(4, 16), torch.randn(4, 3, 24)).logsumexp(-1).mean().backward()
    opt.step()
    assert all(torch.equal(before[k], v) for k, v in model.frames.state_dict().items())
    assert model.query.weight.grad is not None
    # the pixel branch, where there is one, trains with the decoder
    assert (model.pixels is not None) == pixel_tokens
    assert not pixel_tokens or all(p.grad is not None for p in model.pixels.parameters())


def test_mirrored_images_are_flips_of_the_originals():
    images = torch.randint(0, 255, (64, 6, 8, 3), dtype=torch.uint8)
    out = tp.mirrored(images, np.random.default_rng(0))
    flips = [lambda x: x, lambda x: x.flip(1), lambda x: x.flip(0), lambda x: x.flip(0).flip(1)]
    used = [next(k for k, f in enumerate(flips) if torch.equal(f(a), b)) for a, b in zip(images, out)]
    assert set(used) == {0, 1, 2, 3}      # all four mirror images occur, nothing else does


def test_goal_order_rule_reads_only_positions_in_the_goal():
    goal = "place red mug, toy car, green cylinder, and teddy bear in brown box"
    assert tp.goal_pattern(goal, "place toy car in blue box") == (0, 3, 4, 10, "blue", 12)
    other = "place teddy bear, red mug, toy car, and green cylinder in brown box"

    def rows(goals, subgoals, candidates, labels):
        n = len(goals)
        return OracleDataset(None, np.zeros((n, 1, 2, 2, 3), np.uint8), np.zeros((n, 1, 7), np.float32), subgoals,
                             goals, np.arange(n), candidates, np.array(labels), 0.0)

    # trained where the answer is always the goal's second object in the brown box
    train = rows([goal, other], ["place toy car in brown box", "place red mug in brown box"], [[], []], [0, 0])
    cands = ["place toy car in brown box", "place red mug in brown box", "place toy car in blue box"]
    test = rows([goal, other], ["place toy car in brown box", "place red mug in brown box"], [cands, cands], [0, 1])
    assert tp.goal_order_accuracy(train, test) == 1.0
