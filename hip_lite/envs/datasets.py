"""The three training sets of the paper, all cut from oracle executions of train tasks.

- D_classify: (observation x_{i,1}, goal g, M candidate subgoals, index of the correct one)
- D_video:    (T-frame trajectory tau_x, subgoal text w)
- D_inv:      (frame x_t, robot state s_t)

One oracle run per train task yields all three; the result is cached (artifact cache), so the
notebooks share it and nothing is generated twice. The same code with split="unseen" makes the
held-out test trajectories.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from hip_lite import PACKAGE_DIR
from hip_lite.core.cache import ArtifactCache, source_hash
from hip_lite.core.parallel import chunks, parallel_map
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.envs import get_domain
from hip_lite.envs.oracle import accepts_next, oracle_episode, oracle_states
from hip_lite.envs.robot import actions_from_states

# What an oracle dataset is built by (its cache entries' code version): the simulator's modules and the
# scene's sizes (core/scene.py), not the per-domain model settings beside them (envs/__init__.py,
# envs/settings.py), which a model's budget changes, nor the pretraining corpus (envs/corpus.py)
CODE = tuple(sorted(str(path.relative_to(PACKAGE_DIR)) for path in (PACKAGE_DIR / "envs").glob("*.py")
                    if path.name not in ("__init__.py", "settings.py", "corpus.py"))) + ("core/scene.py",)


@dataclass(frozen=True)
class DatasetConfig:
    env: str
    n_tasks: int
    seed: int = 0
    T: int = FRAMES_PER_SUBGOAL
    split: str = "seen"       # training data always comes from seen tasks; "unseen" makes test data


@dataclass
class OracleDataset:
    config: DatasetConfig
    frames: np.ndarray        # (N, T, H, W, 3) uint8: one row per executed subgoal
    states: np.ndarray        # (N, T, 7) float32
    subgoals: list[str]       # (N,)
    goals: list[str]          # (N,)
    task_index: np.ndarray    # (N,) which train task each clip came from
    candidates: list[list[str]]  # (N, M) shuffled, for D_classify
    labels: np.ndarray        # (N,) index of the correct subgoal in `candidates`
    seconds: float            # generation wall time

    def __len__(self) -> int:
        return len(self.subgoals)

    def head(self, n: int) -> "OracleDataset":
        """The first n subgoal clips (e.g. the paper's 100 held-out trajectories)."""
        if n > len(self):
            raise ValueError(f"asked for {n} clips, the dataset has {len(self)}; generate more tasks")
        return OracleDataset(self.config, self.frames[:n], self.states[:n], self.subgoals[:n], self.goals[:n],
                             self.task_index[:n], self.candidates[:n], self.labels[:n], self.seconds)

    def classify(self):
        """D_classify: (x_{i,1} (N,H,W,3), goals, candidates (N,M), labels (N,))."""
        return self.frames[:, 0], self.goals, self.candidates, self.labels

    def video(self):
        """D_video: (tau_x (N,T,H,W,3), subgoal texts)."""
        return self.frames, self.subgoals

    def inverse_dynamics(self):
        """D_inv: (frames (N*T,H,W,3), states (N*T,7))."""
        n, t = self.frames.shape[:2]
        return self.frames.reshape(n * t, *self.frames.shape[2:]), self.states.reshape(n * t, -1)

    def summary(self) -> dict:
        """Sizes and generation throughput."""
        n_frames = int(np.prod(self.frames.shape[:2]))
        return {"env": self.config.env, "tasks": self.config.n_tasks, "subgoal_clips": len(self),
                "frames": n_frames, "seconds": round(self.seconds, 1),
                "frames_per_second": round(n_frames / max(self.seconds, 1e-9), 1)}


def _oracle_clips(job: tuple[DatasetConfig, list]) -> list[tuple[int, str, list]]:
    """Worker: run the oracle on a chunk of (index, task) and return its clips per task."""
    config, indexed_tasks = job
    domain = get_domain(config.env)
    out = []
    with domain.make_env() as env:
        for index, task in indexed_tasks:
            goal, success, clips = oracle_episode(domain, env, task, config.T)
            if success < 1.0:
                raise RuntimeError(f"the oracle failed on train task {index} ({goal!r}): a domain bug")
            out.append((index, goal, clips))
    return out


def valid_next_steps(data: OracleDataset, chosen: list[str]) -> np.ndarray:
    """Per row, whether the oracle accepts `chosen[row]` as a valid next step in the row's scene
    (`oracle.accepts_next`): the row's own subgoal, or another that the oracle can do first and still
    complete the task. Each task with a row to check is replayed, unrendered, to the row's scene."""
    config = data.config
    domain = get_domain(config.env)
    tasks = domain.sample_tasks(config.split, config.n_tasks, config.seed, purpose="train")
    valid = np.array([w == truth for w, truth in zip(chosen, data.subgoals)])
    to_check = {int(data.task_index[i]) for i in np.flatnonzero(~valid)}
    with domain.make_env() as env:
        for i in range(len(data)):
            task_i = int(data.task_index[i])
            if task_i not in to_check:
                continue
            if i == 0 or data.task_index[i - 1] != task_i:
                env.reset(tasks[task_i])
            if env.next_subgoal() != data.subgoals[i]:
                raise RuntimeError(f"replaying task {task_i} did not reach row {i}'s scene: a domain bug")
            if not valid[i]:
                valid[i] = accepts_next(env, chosen[i], config.T)
            env.execute(actions_from_states(oracle_states(env, data.subgoals[i], config.T)), render=False)
    return valid


def candidates_for(domain, goal: str, correct: str, rng: np.random.Generator) -> tuple[list[str], int]:
    """M candidates: the correct subgoal plus M-1 others a text-only planner could propose, shuffled."""
    pool = [w for w in dict.fromkeys(domain.candidate_subgoals(goal)) if w != correct]
    others = list(rng.choice(pool, size=min(domain.num_candidates - 1, len(pool)), replace=False))
    candidates = [correct] + [str(w) for w in others]
    order = rng.permutation(len(candidates))
    return [candidates[i] for i in order], int(np.argsort(order)[0])


def generate_dataset(config: DatasetConfig, workers: int = 1) -> OracleDataset:
    """Run the oracle on `config.n_tasks` tasks of `config.split` and cut the three datasets."""
    domain = get_domain(config.env)
    tasks = list(enumerate(domain.sample_tasks(config.split, config.n_tasks, config.seed, purpose="train")))
    return _oracle_dataset(config, tasks, np.random.default_rng(config.seed), workers)


def _oracle_dataset(config: DatasetConfig, tasks: list, rng: np.random.Generator, workers: int) -> OracleDataset:
    """The oracle's clips of (index, task) pairs, with D_classify's candidates drawn from `rng`."""
    domain = get_domain(config.env)
    start = time.time()
    jobs = [(config, chunk) for chunk in chunks(tasks, max(1, workers) * 4)]
    per_task = [row for rows in parallel_map(_oracle_clips, jobs, workers, desc=f"oracle data {config.env}")
                for row in rows]
    frames, states, subgoals, goals, index, cands, labels = [], [], [], [], [], [], []
    for task_i, goal, clips in sorted(per_task, key=lambda r: r[0]):
        for clip in clips:
            frames.append(clip.frames)
            states.append(clip.states)
            subgoals.append(clip.subgoal)
            goals.append(goal)
            index.append(task_i)
            c, label = candidates_for(domain, goal, clip.subgoal, rng)
            cands.append(c)
            labels.append(label)
    return OracleDataset(config, np.stack(frames), np.stack(states), subgoals, goals, np.array(index),
                         cands, np.array(labels), time.time() - start)


def load_dataset(env: str, n_tasks: int, seed: int = 0, workers: int = 1, split: str = "seen",
                 cache: ArtifactCache | None = None) -> OracleDataset:
    """The cached oracle dataset for (env, n_tasks, seed, split), generated on first use.

    Above `SHARD_TASKS` tasks (the paper's dataset sizes) it is built shard by shard and its frames stay
    on disk, a read-only memory map: the rest of it is small (`_large_dataset`)."""
    config = DatasetConfig(env, n_tasks, seed, split=split)
    cache = cache or ArtifactCache()
    if n_tasks > SHARD_TASKS:
        return _large_dataset(config, workers, cache)
    return cache.get_or_build("oracle_dataset", asdict(config), source_hash(*CODE),
                              lambda: generate_dataset(config, workers))


# --- datasets at the paper's sizes ---------------------------------------------------------------
SHARD_TASKS = 1000   # tasks per shard of a large dataset; a shard's frames (~0.7 GB) are the memory it needs


def _large_dataset(config: DatasetConfig, workers: int, cache: ArtifactCache) -> OracleDataset:
    """The dataset of `config.n_tasks` tasks, its frames a memory map of one file beside its cache entry.

    Built in shards of `SHARD_TASKS` consecutive tasks, each cached as it is done (a killed build resumes
    at the next shard), then joined. The tasks are those of the one-shard dataset and on (sampling is
    sequential), so shard 0 is exactly `load_dataset(env, SHARD_TASKS)`; shard k > 0 draws its candidates
    from its own stream."""
    key, code = asdict(config), source_hash(*CODE)
    frames_path = cache.path("oracle_dataset", key, code).with_suffix(".frames")
    meta = cache.load("oracle_dataset", key, code)
    if meta is None or not frames_complete(frames_path, meta["shape"]):
        meta = _build_large(config, workers, cache, frames_path)
        cache.save("oracle_dataset", key, code, meta)
    data = meta["dataset"]
    data.frames = np.memmap(frames_path, dtype=np.uint8, mode="r", shape=meta["shape"])
    return data


def write_joined(path, arrays) -> None:
    """Write `arrays` one after another into the raw file `path` (atomically: a temporary file, then renamed),
    for a memory map over all of them."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.parent.mkdir(parents=True, exist_ok=True)
    with open(tmp, "wb") as out:
        for a in arrays:
            out.write(np.ascontiguousarray(a).tobytes())
    tmp.replace(path)


def frames_complete(path, shape) -> bool:
    return path.exists() and path.stat().st_size == int(np.prod(shape))


def _build_large(config: DatasetConfig, workers: int, cache: ArtifactCache, frames_path) -> dict:
    """Generate (or take from the cache) every shard, then write their frames into one file."""
    domain = get_domain(config.env)
    tasks = list(enumerate(domain.sample_tasks(config.split, config.n_tasks, config.seed, purpose="train")))
    shards = [_shard(config, k, tasks[start:start + SHARD_TASKS], workers, cache)
              for k, start in enumerate(range(0, len(tasks), SHARD_TASKS))]
    write_joined(frames_path, [shard.frames for shard in shards])
    joined = OracleDataset(config, None, np.concatenate([s.states for s in shards]),
                           [w for s in shards for w in s.subgoals], [g for s in shards for g in s.goals],
                           np.concatenate([s.task_index for s in shards]), [c for s in shards for c in s.candidates],
                           np.concatenate([s.labels for s in shards]), sum(s.seconds for s in shards))
    return {"dataset": joined, "shape": (len(joined),) + shards[0].frames.shape[1:]}


def _shard(config: DatasetConfig, k: int, tasks: list, workers: int, cache: ArtifactCache) -> OracleDataset:
    if k == 0:
        return load_dataset(config.env, SHARD_TASKS, config.seed, workers, config.split, cache)
    key = {"env": config.env, "seed": config.seed, "T": config.T, "split": config.split, "shard": k,
           "shard_tasks": SHARD_TASKS, "tasks": len(tasks)}      # shared by every dataset that has this shard
    rng = np.random.default_rng([config.seed, k])
    return cache.get_or_build("oracle_dataset_shard", key, source_hash(*CODE),
                              lambda: _oracle_dataset(config, tasks, rng, workers))
