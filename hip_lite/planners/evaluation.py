"""Closed-loop evaluation: success rate of a planner on seen or unseen tasks, with timings."""
from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm

from hip_lite.core.parallel import chunks, parallel_map, progress_enabled
from hip_lite.core.scales import get_scale
from hip_lite.core.timing import Timer
from hip_lite.envs import check_split, get_domain
from hip_lite.planners import make_planner
from hip_lite.planners.episodes import run_episode

# Tasks are drawn before any runs, and at a few seconds each 10,000 already take a day: more is a typo.
MAX_TASKS = 10_000


def _evaluate_chunk(job) -> list[dict]:
    env_name, planner_name, scale, indexed_tasks, desc, judge = job
    domain = get_domain(env_name)
    planner = make_planner(planner_name, env_name, scale)
    rows = []
    with domain.make_env() as env:
        for index, task in tqdm(indexed_tasks, desc=desc, disable=not desc, unit="episode"):
            result = run_episode(domain, env, planner, task, judge=judge)
            rows.append({"task": index, **result.as_dict(), "_timer": result.timer})
    return rows


def evaluate(env: str, planner: str, split: str, tasks: int, seed: int = 0, scale: str = "ci",
             workers: int = 1, progress: bool = False, judge: bool = False) -> dict:
    """Evaluate `planner` on `tasks` tasks of `split`; returns the JSON-ready report. With `progress`, a bar
    on stderr counts episodes (one process) or the workers' shares of them; with `judge`, each episode's
    choices are judged as valid next steps or not (`run_episode`, `choice_kinds`)."""
    domain = get_domain(env)
    check_split(split)
    if tasks > MAX_TASKS:
        raise ValueError(f"{tasks:,} tasks is more than one evaluation runs (at most {MAX_TASKS:,}); "
                         f"for more, evaluate several seeds (--seed)")
    get_scale(scale)
    make_planner(planner, env, scale)  # fail fast on an unknown planner or missing weights (or a ci run's training)
    indexed = list(enumerate(domain.sample_tasks(split, tasks, seed)))
    desc = f"{planner} on {env}" if progress and progress_enabled() else ""
    jobs = [(env, planner, scale, chunk, desc if workers <= 1 else "", judge) for chunk in chunks(indexed, max(1, workers))]
    rows = [r for rs in parallel_map(_evaluate_chunk, jobs, workers, desc if workers > 1 else "") for r in rs]
    timer = Timer()
    for row in rows:
        timer.merge(row.pop("_timer"))
    successes = [r["success"] for r in rows]
    completed = [c for r in rows for c in r["completed"]]
    return {"env": env, "planner": planner, "split": split, "tasks": tasks, "seed": seed, "scale": scale,
            "success_rate": float(np.mean(successes)) if successes else 0.0,
            "progress_rate": float(np.mean([r["progress"] for r in rows])) if rows else 0.0,
            "subgoals_completed": int(sum(completed)), "subgoals_attempted": len(completed),
            "results": sorted(rows, key=lambda r: r["task"]), "timing": timer.summary()}


def do_nothing_success(env: str, split: str, tasks: int, seed: int = 0) -> float:
    """The success rate of a robot that does nothing, on the tasks `evaluate(env, ..., split, tasks, seed)`
    draws: what already holds at the start. The floor beside a success rate: kitchen-tasks counts a subtask
    that starts done (with probability 0.5 one of the four, as in the paper), so doing nothing scores about
    1/8 there; paint-block and object-arrange start with nothing done."""
    domain = get_domain(env)
    check_split(split)
    scores = []
    with domain.make_env() as world:
        for task in domain.sample_tasks(split, tasks, seed):
            world.reset(task)
            scores.append(float(world.success()))
    return float(np.mean(scores)) if scores else 0.0


AFTER = ("first plan", "after a completed plan", "after a failed plan")


def what_came_before(row: dict) -> list[str]:
    """For each executed plan of an episode's result row, what came before it (one of `AFTER`)."""
    return [AFTER[0 if i == 0 else 1 if row["completed"][i - 1] else 2] for i in range(len(row["completed"]))]


def completion_after(reports) -> dict:
    """How often an executed plan completed its subgoal, by what came before it in its episode: the task's
    first plan, a plan after a completed one, a plan after a failed one; (completed, plans) each, summed
    over `evaluate` reports. Notebook 03 measures plans from the states the oracle reaches; this shows
    what the closed loop's own states do to them."""
    counts = {k: [0, 0] for k in AFTER}
    for report in reports:
        for row in report["results"]:
            for done, before in zip(row["completed"], what_came_before(row)):
                counts[before][0] += int(done)
                counts[before][1] += 1
    return {k: tuple(v) for k, v in counts.items()}


CHOICE_KINDS = ("valid, completed", "valid, not completed", "not a valid next step")


def choice_kinds(reports, after: str | None = None) -> dict:
    """Where a closed loop's subgoal budget went, summed over `evaluate(..., judge=True)` reports: its choices
    that were a valid next step and whose plan completed them, those whose plan did not, and the choices that
    were not a valid next step (on object-arrange: the dirty object sent straight to the brown box, a clean one
    to the blue box). `completion_after` counts plans alone; this tells the task level's misses from them.
    With `after` (one of `AFTER`), only the choices made there: after a failed plan, the scene a failure left."""
    counts = dict.fromkeys(CHOICE_KINDS, 0)
    for report in reports:
        for row in report["results"]:
            for valid, done, before in zip(row["valid"], row["completed"], what_came_before(row)):
                if after in (None, before):
                    counts[CHOICE_KINDS[0 if valid and done else 1 if valid else 2]] += 1
    return counts


def dead_ends(reports, after: str | None = None) -> dict:
    """Of a closed loop's choices that were not a valid next step, those made where no step of the task's plan
    was valid any more (`episodes.any_valid_step`: no chooser could have done better there) and those made where
    one was; summed over `evaluate(..., judge=True)` reports, with `after` as in `choice_kinds`."""
    counts = {"no valid step left": 0, "a valid step left": 0}
    for report in reports:
        for row in report["results"]:
            for valid, left, before in zip(row["valid"], row["recoverable"], what_came_before(row)):
                if not valid and after in (None, before):
                    counts["a valid step left" if left else "no valid step left"] += 1
    return counts


def mean_and_stderr(values) -> tuple[float, float]:
    """Mean and standard error over seeds (the paper's +-); the error is undefined (nan) for one seed."""
    v = np.asarray(values, dtype=float)
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")


def percent_mean_and_stderr(values) -> tuple[float, float]:
    """`mean_and_stderr` of rates in [0, 1], in %, as the paper reports success."""
    mean, se = mean_and_stderr(values)
    return 100 * mean, 100 * se


def success_over_seeds(env: str, planner: str, split: str, tasks: int, seeds, scale: str = "ci",
                       workers: int = 1) -> tuple[float, float]:
    """Success rate of `planner` on `tasks` tasks per seed: (mean, standard error) over `seeds`."""
    return mean_and_stderr([evaluate(env, planner, split, tasks, seed=s, scale=scale, workers=workers)["success_rate"]
                            for s in seeds])
