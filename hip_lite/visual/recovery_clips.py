"""Recovery clips for D_video: the oracle's motions from the scenes an imprecise executor leaves.

The oracle's datasets only show scenes the oracle made: every object dead centre where it was put, nothing dropped.
HiP's plans are a centimetre or so off (notebook 03's pick and place errors), and a plan that fails leaves its
object beside the box or nudged across the table; from such scenes HiP's next plans complete far less often.
Here each subgoal of a train task is carried out twice from the same scene: the oracle's exact motion, rendered (a
clip, kept when it does what its subgoal says), then, from the restored scene, the same motion with its grasp and
release points moved by Gaussian noise, unrendered, which makes the scene the next subgoal starts from. A noisy
execution that misses its subgoal leaves it to be done again, so the next clip starts from the scene the miss left.

Every clip is still the oracle's own motion; only the scenes differ from `envs.datasets`. This module lives
outside `envs/` because every file there is hashed into each cached dataset's key.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from hip_lite.core.cache import ArtifactCache, source_hash
from hip_lite.core.parallel import chunks, parallel_map
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.envs import get_domain
from hip_lite.envs.base import Waypoint
from hip_lite.envs.clips import Clip, execute_recorded
from hip_lite.envs.datasets import CODE, DatasetConfig, OracleDataset, candidates_for, load_dataset
from hip_lite.envs.oracle import waypoint_states
from hip_lite.envs.robot import actions_from_states

RECOVERY_SEED = 2   # its train tasks are drawn apart from the oracle datasets' (seeds 0 and `envs.EXTRA_SEED`)


@dataclass(frozen=True)
class RecoveryConfig:
    env: str
    n_tasks: int
    seed: int = RECOVERY_SEED
    pick_sigma_m: float = 0.015    # noise (m, per horizontal axis) on the grasp point: about hip's pick error
    place_sigma_m: float = 0.015   # and on the release point (calibrated object-arrange: 1.3 and 0.8 cm)
    T: int = FRAMES_PER_SUBGOAL


def noisy_waypoints(waypoints: list[Waypoint], rng: np.random.Generator, pick_sigma: float,
                    place_sigma: float) -> list[Waypoint]:
    """The waypoints with the approach and grasp (up to the first arrival with suction on) moved by one horizontal
    offset, and the rest (lift, carry, release) by another."""
    grasp = next((i for i, w in enumerate(waypoints) if w.suction), len(waypoints) - 1)
    pick, place = rng.normal(0.0, pick_sigma, 2), rng.normal(0.0, place_sigma, 2)
    moved = []
    for i, w in enumerate(waypoints):
        dx, dy = pick if i <= grasp else place
        moved.append(Waypoint((w.position[0] + dx, w.position[1] + dy, w.position[2]), w.suction))
    return moved


def recovery_episode(env, task, cfg: RecoveryConfig, rng: np.random.Generator) -> list[Clip]:
    """One train task's clips: the oracle's exact motion per subgoal from scenes its noisy twin leaves."""
    obs, clips = env.reset(task), []
    for _ in range(env.domain.max_subgoals):
        if env.success() >= 1.0 or (subgoal := env.next_subgoal()) is None:
            break
        try:
            waypoints = env.subgoal_waypoints(subgoal)
            states = waypoint_states(env, waypoints, cfg.T)
        except ValueError:       # the noisy executions left a scene the oracle has no plan from
            break
        snap = env.snapshot()
        frames, recorded = execute_recorded(env, obs, actions_from_states(states))
        if env.subgoal_done(subgoal):
            clips.append(Clip(subgoal, np.stack(frames), np.stack(recorded).astype(np.float32)))
        env.restore(snap)
        noisy = noisy_waypoints(waypoints, rng, cfg.pick_sigma_m, cfg.place_sigma_m)
        env.execute(actions_from_states(waypoint_states(env, noisy, cfg.T)), render=False)
        obs = env.observe()
    return clips


def _recovery_clips(job: tuple[RecoveryConfig, list]) -> list[tuple[int, str, list[Clip]]]:
    """Worker: the clips of a chunk of (index, task)."""
    cfg, indexed_tasks = job
    domain = get_domain(cfg.env)
    with domain.make_env() as env:
        return [(i, domain.goal_text(task), recovery_episode(env, task, cfg, np.random.default_rng([cfg.seed, i])))
                for i, task in indexed_tasks]


def generate_recovery_dataset(cfg: RecoveryConfig, workers: int = 1) -> OracleDataset:
    """The recovery clips of `cfg.n_tasks` seen train tasks, as an `OracleDataset` (D_classify's candidates too)."""
    domain = get_domain(cfg.env)
    start = time.time()
    tasks = list(enumerate(domain.sample_tasks("seen", cfg.n_tasks, cfg.seed, purpose="train")))
    jobs = [(cfg, chunk) for chunk in chunks(tasks, max(1, workers) * 4)]
    per_task = sorted((r for rows in parallel_map(_recovery_clips, jobs, workers, desc=f"recovery clips {cfg.env}")
                       for r in rows), key=lambda r: r[0])
    rows = [(i, goal, clip) for i, goal, clips in per_task for clip in clips]
    if not rows:
        raise RuntimeError(f"no recovery clip in {cfg.n_tasks} tasks of {cfg.env}")
    rng = np.random.default_rng([cfg.seed, 99])
    drawn = [candidates_for(domain, goal, clip.subgoal, rng) for _, goal, clip in rows]
    return OracleDataset(DatasetConfig(cfg.env, cfg.n_tasks, cfg.seed, cfg.T), np.stack([c.frames for *_, c in rows]),
                         np.stack([c.states for *_, c in rows]), [c.subgoal for *_, c in rows],
                         [goal for _, goal, _ in rows], np.array([i for i, *_ in rows]),
                         [c for c, _ in drawn], np.array([label for _, label in drawn]), time.time() - start)


def load_recovery_dataset(cfg: RecoveryConfig, workers: int = 1, cache: ArtifactCache | None = None) -> OracleDataset:
    """The cached recovery dataset of `cfg`, generated on first use."""
    cache = cache or ArtifactCache()
    code = source_hash(*CODE, "visual/recovery_clips.py")
    return cache.get_or_build("recovery_dataset", asdict(cfg), code, lambda: generate_recovery_dataset(cfg, workers))


def load_clips(env: str, n_tasks: int, seed: int = 0, recovery: bool = False, workers: int = 1,
               cache: ArtifactCache | None = None) -> OracleDataset:
    """The oracle dataset of (env, n_tasks, seed), or with `recovery` the recovery dataset of as many tasks
    (`RecoveryConfig`'s noise): D_video's two sources."""
    if recovery:
        return load_recovery_dataset(RecoveryConfig(env, n_tasks, seed), workers, cache)
    return load_dataset(env, n_tasks, seed=seed, workers=workers, cache=cache)
