"""A ladder rung's closed loop: HiP's success on unseen tasks, and where its subgoal budget went.

Each choice HiP makes is judged (`evaluate(..., judge=True)`): was it a valid next step, did its plan complete
it, what came before it (the task's first plan, a completed plan, a failed one), and where it was not valid,
whether any step of the task's plan still was (a scene a failure left may have none: no chooser could help).
"""
from __future__ import annotations

from hip_lite.planners.evaluation import AFTER, choice_kinds, completion_after, dead_ends, evaluate

LOOP_PLANNERS = ("hip", "hip-oracle-subgoals")


def closed_loop(env: str, tasks: int, seeds, workers: int = 1, planners=LOOP_PLANNERS) -> dict:
    """Success, progress, `completion_after` and `choice_kinds` of each of `planners` on unseen tasks, per seed."""
    out = {}
    for planner in planners:
        reports = [evaluate(env, planner, "unseen", tasks, seed=s, scale="full", workers=workers, progress=True,
                            judge=True) for s in seeds]
        out[planner] = {"success": [r["success_rate"] for r in reports], "progress": [r["progress_rate"] for r in reports],
                        "completion_after": completion_after(reports), "choices": choice_kinds(reports),
                        "choices_after": {k: choice_kinds(reports, k) for k in AFTER},
                        "dead_ends_after": {k: dead_ends(reports, k) for k in AFTER}}
    return out


def choice_lines(rows: list[dict]) -> list[str]:
    """Where HiP's subgoal budget went on each rung whose closed loop judged its choices (`choice_kinds`)."""
    lines = []
    for row in rows:
        kinds = row["loop"]["hip"].get("choices")
        if kinds:
            total = sum(kinds.values())
            lines.append(f"  rung '{row['name']}', hip's {total} choices: "
                         + "; ".join(f"{k} {n} ({n / total:.0%})" for k, n in kinds.items()))
        ends = row["loop"]["hip"].get("dead_ends_after", {})     # recorded since 'grown video data (paint-block)'
        for before, some in row["loop"]["hip"].get("choices_after", {}).items():   # recorded since 'grown video data'
            where = f" (of those not valid: {'; '.join(f'{k} {n}' for k, n in ends[before].items())})" if ends else ""
            lines.append(f"    {before} ({sum(some.values())}): " + "; ".join(f"{k} {n}" for k, n in some.items()) + where)
    return lines


def summed(a, b):
    """Counts `a` + `b`: key by key in dicts, pairwise in lists, at any depth (a rung's closed loop on more seeds)."""
    if isinstance(a, dict):
        return {k: summed(v, b[k]) for k, v in a.items()}
    return [x + y for x, y in zip(a, b)] if isinstance(a, list) else a + b
