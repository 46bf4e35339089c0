"""The pretraining corpus (envs/corpus.py): varied scenes, motions that do what their captions say, none of the
domains' goals, deterministic clips, cached in shards."""
import numpy as np
import pytest

from hip_lite.core.cache import ArtifactCache
from hip_lite.envs import DOMAINS, corpus, object_catalogue
from hip_lite.envs.base import words


@pytest.fixture(scope="module")
def world():
    w = corpus.CorpusWorld()
    yield w
    w.close()


def scene_with(motion: str, seed: int = 0) -> corpus.CorpusScene:
    rng = np.random.default_rng(seed)
    while (scene := corpus.sample_scene(rng)).motion != motion:
        pass
    return scene


def test_a_clip_is_T_frames_states_and_a_caption_in_the_corpus_words(world):
    frames, states, caption = corpus.corpus_clip(world, corpus.sample_scene(np.random.default_rng(3)), 16)
    assert frames.shape == (16, 48, 64, 3) and frames.dtype == np.uint8 and states.shape == (16, 7)
    assert set(words(caption)) <= set(corpus.CAPTION_WORDS)
    assert np.abs(frames[-1].astype(int) - frames[0]).mean() > 0.5      # something moved


@pytest.mark.parametrize("motion", ["fall", "lift and drop", "push"])
def test_motions_move_the_object_their_caption_names(world, motion):
    for seed in range(6):
        scene = scene_with(motion, seed)
        world.build(scene)
        before = world.pose(world.bodies[scene.actor])
        caption = corpus.corpus_clip(world, scene, 16)[2]
        moved = np.linalg.norm(world.pose(world.bodies[scene.actor]) - before)
        o = scene.objects[scene.actor]
        assert f"{o.size} {o.color} {o.shape}" in caption
        said = {"fall": "falls onto", "lift and drop": "lifts", "push": "pushes"}[motion]
        # what the caption says happened did: a fall drops 30 cm, a lift carries it, a push moves it
        assert (said in caption) == (moved >= {"fall": 0.2, "lift and drop": 0.05, "push": 0.01}[motion]), (caption, moved)


def test_the_corpus_is_none_of_the_domains():
    rng = np.random.default_rng(0)
    captions = [corpus.caption(corpus.sample_scene(rng)) for _ in range(300)]
    for domain in DOMAINS.values():
        plan_words = {tuple(words(w)) for task in domain.sample_tasks("seen", 20, 0) for w in domain.plan_of(task)}
        assert not any(tuple(words(c)) in plan_words for c in captions), domain.name
    assert not {i for _, i in object_catalogue._GADGETS} & set(corpus.GADGETS)   # object-arrange's meshes left out
    assert set(corpus.CAPTION_WORDS) - {w for d in DOMAINS.values() for t in d.sample_tasks("seen", 50, 0)
                                        for w in words(d.goal_text(t))}   # a wider vocabulary than the goals'
    assert len({s for c in captions for s in [c]}) > 200                # varied


def test_clips_are_the_same_however_they_are_generated_and_cached_in_shards(tmp_path, monkeypatch):
    whole = corpus.generate_corpus([0, 1, 2, 3, 4], seed=7, T=6)
    alone = corpus.generate_corpus([3], seed=7, T=6)
    assert np.array_equal(whole.frames[3], alone.frames[0]) and whole.captions[3] == alone.captions[0]
    monkeypatch.setattr(corpus, "SHARD_CLIPS", 2)
    cache = ArtifactCache(tmp_path)
    loaded = corpus.load_corpus(5, seed=7, T=6, cache=cache)
    assert isinstance(loaded.frames, np.memmap) and len(loaded) == 5
    assert np.array_equal(loaded.frames, whole.frames) and loaded.captions == whole.captions
    assert len(list((tmp_path / "corpus_shard").glob("*.pkl"))) == 3
    smaller = corpus.load_corpus(4, seed=7, T=6, cache=cache)      # reuses the first two shards
    assert np.array_equal(smaller.frames, whole.frames[:4])
    assert len(list((tmp_path / "corpus_shard").glob("*.pkl"))) == 3
