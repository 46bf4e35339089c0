"""Which subgoals are valid next steps in a dataset row's scene, by the oracle's judgement.

A row of D_classify labels one candidate: the subgoal the oracle did next. Often others are as good
(object-arrange's clean objects may go to the brown box in any order; paint-block may paint gray
before green). `oracle.accepts_next` decides one candidate in one scene; here each row's scene is
rebuilt by replaying its task, unrendered, along the oracle's plan, so that rows can be checked
after the fact: f_phi's choices (`valid_next_steps`) or every candidate of every row, a set-valued
label to train f_phi on (`valid_candidates`).
"""
from __future__ import annotations

from dataclasses import asdict
from typing import Any, Callable

import numpy as np

from hip_lite.core.cache import ArtifactCache, source_hash
from hip_lite.core.parallel import chunks, parallel_map
from hip_lite.envs import get_domain
from hip_lite.envs.datasets import CODE, DatasetConfig, OracleDataset
from hip_lite.envs.oracle import accepts_next, oracle_states
from hip_lite.envs.robot import actions_from_states

CODE_VERSION = "valid-candidates-1"


def replay_rows(config: DatasetConfig, task_index: np.ndarray, subgoals: list[str], rows: set[int],
                visit: Callable[[Any, int], Any]) -> dict[int, Any]:
    """{i: visit(env, i)} for each row i in `rows`, called in row i's scene (before its subgoal runs).
    Rows are a dataset's, in order: `task_index` and `subgoals` say whose task and which step each is."""
    domain = get_domain(config.env)
    tasks = domain.sample_tasks(config.split, config.n_tasks, config.seed, purpose="train")
    wanted = {int(task_index[i]) for i in rows}
    out = {}
    with domain.make_env() as env:
        for i, task_i in enumerate(int(t) for t in task_index):
            if task_i not in wanted:
                continue
            if i == 0 or task_index[i - 1] != task_i:
                env.reset(tasks[task_i])
            if env.next_subgoal() != subgoals[i]:
                raise RuntimeError(f"replaying task {task_i} did not reach row {i}'s scene: a domain bug")
            if i in rows:
                out[i] = visit(env, i)
            env.execute(actions_from_states(oracle_states(env, subgoals[i], config.T)), render=False)
    return out


def valid_next_steps(data: OracleDataset, chosen: list[str]) -> np.ndarray:
    """Per row, whether the oracle accepts `chosen[row]` as a valid next step in the row's scene: the row's
    own subgoal, or another that the oracle can do first and still complete the task."""
    valid = np.array([w == truth for w, truth in zip(chosen, data.subgoals)])
    rows = {int(i) for i in np.flatnonzero(~valid)}
    checked = replay_rows(data.config, data.task_index, data.subgoals, rows,
                          lambda env, i: accepts_next(env, chosen[i], data.config.T))
    for i, ok in checked.items():
        valid[i] = ok
    return valid


def valid_candidates(data: OracleDataset, workers: int = 1, cache: ArtifactCache | None = None) -> np.ndarray:
    """(N, M) bool: each row's candidates the oracle accepts as a valid next step (the labelled one always
    is). Cached beside the dataset; replaying costs about as much as generating it unrendered."""
    cache = cache or ArtifactCache()
    return cache.get_or_build("valid_candidates", asdict(data.config), source_hash(*CODE) + CODE_VERSION,
                              lambda: _all_valid_candidates(data, workers))


def _all_valid_candidates(data: OracleDataset, workers: int) -> np.ndarray:
    starts = [0] + [i for i in range(1, len(data)) if data.task_index[i] != data.task_index[i - 1]]
    ends = starts[1:] + [len(data)]
    blocks = [(a, b) for part in chunks(list(zip(starts, ends)), max(1, workers) * 4)
              for a, b in [(part[0][0], part[-1][1])]]     # contiguous rows of whole tasks
    jobs = [(data.config, data.task_index[a:b], data.subgoals[a:b], data.candidates[a:b]) for a, b in blocks]
    return np.concatenate(parallel_map(_valid_block, jobs, workers, desc=f"valid next steps {data.config.env}"))


def _valid_block(job) -> np.ndarray:
    """Worker: the valid-candidate mask of a block of whole tasks' rows."""
    config, task_index, subgoals, candidates = job
    checked = replay_rows(config, task_index, subgoals, set(range(len(subgoals))),
                          lambda env, i: [w == subgoals[i] or accepts_next(env, w, config.T) for w in candidates[i]])
    return np.array([checked[i] for i in range(len(subgoals))], dtype=bool)
