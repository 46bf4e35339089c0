"""The ladder: what each change to the scene, the data or the models does to HiP, one change at a time.

Every rung (`ladder_rungs.RUNGS`) adds one change to the rung before and is measured the same way:
- plan success on notebook 03's 100 unseen subgoals (one plan each, 25 DDIM steps, omega 4 / omega' 1,
  executed through the inverse dynamics from the state the oracle reaches), with what the failed plans did,
  and (`given_oracle_maps`) with the pick and place maps pointing where the oracle picks and places, on its
  cell or spread over the cells around the point: what a perfect head would give; and the same plans' success
  by what each subgoal moves (`success_by_subject`; `--by-subject` adds it to a rung measured without it);
- the closed loop on unseen tasks: success and progress of `hip` and `hip-oracle-subgoals`, and how
  often a plan completes its subgoal as a task's first plan, after a completed one and after a failed one;
- what its models cost to train (the minutes of training, wall time, in their released weights' records).
A measured rung can also be probed (`--retry-probe`, `planners.diagnosis.retry_probe`): does a failed plan of
HiP with oracle subgoals fail because of the scene it started from, or because of the one a failure left?
A rung that changes f_phi can also record its choices on held-out rows (`--selection`, `f_phi_selection`).

A rung's scene (hip_lite.core.scene) is fixed when the package is imported, so each rung is measured in its
own process: `python -m hip_lite.report.ladder --env ENV --rung NAME` starts one with the rung's scene.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from dataclasses import asdict

import matplotlib.pyplot as plt
import numpy as np

from hip_lite.core.figures import load_result, save_result
from hip_lite.core.scene import SCENE_ENV_VAR, active_scene, run_in_scene
from hip_lite.envs import domain_settings, get_domain
from hip_lite.envs.datasets import load_dataset
from hip_lite.report import runtime
from hip_lite.planners import make_planner
from hip_lite.planners.diagnosis import retry_probe
from hip_lite.report.ladder_loop import LOOP_PLANNERS, closed_loop, summed
from hip_lite.report.ladder_rungs import RUNGS, Rung
from hip_lite.task import language, subgoal_classifier as tp
from hip_lite.task.proposer import LMProposer

# the released models a domain's HiP reads, by weights name (the language model is shared by the domains)
MODELS = ("video_autoencoder-{env}", "video_diffusion-{env}", "trajectory_classifier-{env}", "grounding_refit-{env}",
          "inverse_dynamics-{env}-resnet", "subgoal_classifier-{env}")


# what a task-level rung keeps of the rung before it
PLAN_FIELDS = ("plan_success", "outcomes", "pick_error_cm", "place_error_cm", "seconds_per_plan", "cases",
               "given_oracle_maps", "success_by_subject")


def rungs_of(env: str) -> list[Rung]:
    """The rungs that apply to `env`, in ladder order."""
    return [r for r in RUNGS if r.env in (None, env)]


def rung(name: str) -> Rung:
    """The rung called `name`; raises ValueError listing the rungs."""
    for r in RUNGS:
        if r.name == name:
            return r
    raise ValueError(f"unknown rung {name!r}; rungs: {', '.join(r.name for r in RUNGS)}")


def _released_plans(env: str, n_cases: int = 100, seed: int = 0) -> dict:
    """Notebook 03's `n_cases` unseen subgoals (of 50 tasks), the released planner's plans for them (one each)
    and what executing each did (`follow_plans`), with the planner, p_psi and the sampling time per plan."""
    # lazy: importing the video model flushes denormal floats (visual.noise_model); reading the ladder must not
    from hip_lite.action import inverse_dynamics as inverse_dynamics_model
    from hip_lite.task import language
    from hip_lite.visual import plan_evaluation as pe
    from hip_lite.visual.video_planner import VideoPlanner

    chosen = pe.drawn_cases(env, 50, n_cases, seed)
    planner = VideoPlanner.released(env, language.load_released())
    inverse_dynamics = inverse_dynamics_model.load_released(env, "resnet")
    plans, seconds = pe.plan_cases(planner, chosen, seed=seed)
    return {"cases": chosen, "planner": planner, "inverse_dynamics": inverse_dynamics, "plans": plans,
            "seconds": seconds, "outcomes": pe.follow_plans(env, chosen, plans, inverse_dynamics)}


def _by_subject(env: str, planned: dict) -> dict:
    from hip_lite.visual import plan_evaluation as pe
    return pe.success_by_subject(env, [c.subgoal for c in planned["cases"]], planned["outcomes"])


def plan_success(env: str, n_cases: int = 100, seed: int = 0) -> dict:
    """Notebook 03's measure: plan success and failure outcomes of the released planner on its unseen subgoals,
    also by what each subgoal moves (`success_by_subject`)."""
    from hip_lite.visual import plan_evaluation as pe

    planned = _released_plans(env, n_cases, seed)
    chosen, planner, inverse_dynamics, plans = (planned[k] for k in ("cases", "planner", "inverse_dynamics", "plans"))
    outcomes = pe.outcome_fractions(planned["outcomes"])
    grasp = pe.grasp_errors(env, chosen, plans, inverse_dynamics, seed)
    given = {}
    for name, bilinear in (("cells", False), ("bilinear", True)):     # the maps' share of the failures
        oracle_plans = pe.plans_given_maps(planner, chosen, pe.oracle_map_logits(env, chosen, inverse_dynamics, bilinear),
                                           seed=seed)
        given[name] = pe.outcome_fractions(pe.follow_plans(env, chosen, oracle_plans, inverse_dynamics))["done"]
    return {"plan_success": outcomes["done"], "outcomes": outcomes, "pick_error_cm": grasp["pick_cm"],
            "place_error_cm": grasp["place_cm"], "seconds_per_plan": planned["seconds"], "cases": len(chosen),
            "given_oracle_maps": given, "success_by_subject": _by_subject(env, planned)}


def training_minutes(env: str) -> dict:
    """Minutes of training (wall time) recorded with each released model the domain's HiP reads (None: not released)."""
    return runtime.training_minutes([pattern.format(env=env) for pattern in MODELS])


def measure(env: str, name: str, loop_tasks: int = 50, seeds=(0,), workers: int = 1) -> dict:
    """Everything a rung reports; must run in a process built with the rung's scene."""
    r = rung(name)
    if active_scene() != r.scene:
        raise RuntimeError(f"rung {name!r} needs {SCENE_ENV_VAR}={r.scene} (this process: {active_scene()}); "
                           f"run python -m hip_lite.report.ladder --env {env} --rung {name!r}")
    if r.env not in (None, env):
        raise ValueError(f"rung {name!r} is a change to {r.env} alone")
    began = time.time()
    if r.task_level:
        before = rung_before(env, name)
        _require_the_same_models_but_f_phi(env, before)
        row = {**{k: before[k] for k in PLAN_FIELDS if k in before}, "carried_from": before["name"],
               "loop": {**before["loop"], **closed_loop(env, before["loop_tasks"], before["seeds"], workers, ("hip",))},
               "loop_tasks": before["loop_tasks"], "seeds": before["seeds"]}
    else:
        row = {**plan_success(env), "loop": closed_loop(env, loop_tasks, seeds, workers), "loop_tasks": loop_tasks,
               "seeds": list(seeds)}
    return {**asdict(r), **row, "training_minutes": training_minutes(env), "seconds": round(time.time() - began, 1)}


def _require_the_same_models_but_f_phi(env: str, before: dict) -> None:
    """A task-level rung keeps the rung before's plans and oracle-subgoal loop: every released model but f_phi must be
    that rung's (same training minutes), or its hip would read other models than those numbers."""
    def besides_f_phi(minutes):
        return {m: v for m, v in minutes.items() if not m.startswith("subgoal_classifier")}
    now = training_minutes(env)
    if besides_f_phi(now) != besides_f_phi(before.get("training_minutes", now)):
        raise RuntimeError(f"the released models besides f_phi are not rung {before['name']!r}'s (their training "
                           f"minutes differ: {besides_f_phi(now)} against {besides_f_phi(before['training_minutes'])})")


def rung_before(env: str, name: str) -> dict:
    """The committed rung just before `name` in `env`'s ladder; raises ValueError if it is not measured."""
    names = [r.name for r in rungs_of(env)]
    before = names[names.index(name) - 1]
    row = next((r for r in committed_rungs(env) if r["name"] == before), None)
    if row is None:
        raise ValueError(f"rung {name!r} keeps rung {before!r}'s plans and oracle-subgoal loop, which {env} has not "
                         f"measured: python -m hip_lite.report.ladder --env {env} --rung {before!r}")
    return row


def record(env: str, row: dict) -> None:
    """Add (or replace) a rung in the committed `figures/ladder_<env>.result.json`."""
    rungs = (load_result(f"ladder_{env}", "full") or {}).get("rungs", {})
    rungs[row["name"]] = row
    ordered = {r.name: rungs[r.name] for r in rungs_of(env) if r.name in rungs}
    save_result({"rungs": ordered}, f"ladder_{env}", "full", seeds=row["seeds"], tasks={"unseen": row["loop_tasks"]},
                env=env, notebook="05_hip")


def committed_rungs(env: str) -> list[dict]:
    """The committed rungs of `env`'s ladder, in ladder order (none measured yet: empty)."""
    return list(((load_result(f"ladder_{env}", "full") or {}).get("rungs") or {}).values())


def rung_summary(row: dict) -> dict:
    """One rung's headline numbers: plan success (also given the oracle's sub-cell maps, where measured) and
    closed-loop success (in %, mean over seeds) per planner, and the minutes of training recorded with the
    models it read."""
    loop = {planner: 100 * float(np.mean(v["success"])) for planner, v in row["loop"].items()}
    trained = [m for m in row["training_minutes"].values() if m is not None]
    given = (row.get("given_oracle_maps") or {}).get("bilinear")     # measured from the "sub-cell maps" rung on
    return {"rung": row["name"], "change": row["change"], "plan_success": 100 * row["plan_success"], **loop,
            "plan_success_oracle_maps": None if given is None else 100 * given, "training_minutes": round(sum(trained), 1)}


def ladder_lines(env: str, rows: list[dict]) -> list[str]:
    """`env`'s ladder as a table, rung by rung (`rung_summary`). A rung not measured before a measured one was
    not measured on its own (that domain's models were trained with it and the later changes together): it says
    so; one after the last measured rung gives the command that measures it."""
    ladder = rungs_of(env)
    w = max(len(r.name) for r in ladder) + 2     # the rung column fits the longest name
    lines = [f"  {'rung':<{w}}{'plan success':>13}{'(oracle maps)':>14}{'hip':>8}{'oracle subgoals':>17}{'training min':>14}"]
    measured = {row["name"]: row for row in rows}
    later = [i for i, r in enumerate(ladder) if r.name in measured]
    for i, r in enumerate(ladder):
        if r.name in measured:
            s = rung_summary(measured[r.name])
            given = "" if s["plan_success_oracle_maps"] is None else f"{s['plan_success_oracle_maps']:.0f}%"
            lines.append(f"  {s['rung']:<{w}}{s['plan_success']:>12.0f}%{given:>14}{s['hip']:>7.1f}%"
                         f"{s['hip-oracle-subgoals']:>16.1f}%{s['training_minutes']:>14.0f}")
        elif later and i < later[-1]:
            together = ladder[min(j for j in later if j > i)].name
            lines.append(f"  {r.name:<{w}}not on its own: in the models of rung '{together}', measured with it")
        else:
            lines.append(f"  {r.name:<{w}}not measured yet: python -m hip_lite.report.ladder --env {env} --rung '{r.name}'")
    return lines


def retry_probe_lines(env: str, rows: list[dict]) -> list[str]:
    """What `with_retry_probe` found on each of `env`'s rungs that has a probe: (completed, plans) per way of
    trying a failed plan's subgoal again."""
    lines = []
    for row in rows:
        probe = row.get("retry_probe")
        if probe is None:
            continue
        lines.append(f"  rung '{row['name']}', HiP with oracle subgoals on {probe['tasks']} unseen tasks (seed "
                     f"{probe['seed']}): {probe['failed plans']} failed plans; their subgoal completed when")
        for key, label in (("planned again from the scene before", "planned again from the scene before the failure"),
                           ("the oracle from the scene after", "the oracle carries it out from the scene after"),
                           ("the episodes' plans after a failed plan", "(the episodes' own plans after a failed plan)")):
            done, n = probe[key]
            lines.append(f"    {label:<50}{done:>4} of {n:>4}" + (f"  ({done / n:.2f})" if n else ""))
        most = Counter(p["subgoal"] for p in probe["probes"]).most_common(5)
        lines.append("    failed most often: " + "; ".join(f"{w} ({k})" for w, k in most))
    return lines


def ladder_figure(ladders: dict[str, list[dict]]):
    """One panel per domain: plan success and closed-loop success of each planner, rung by rung, with the
    paper's unseen-task success of each planner as a dashed line."""
    most = max(len(rows) for rows in ladders.values())
    fig, axes = plt.subplots(1, len(ladders), figsize=(max(5.2, 0.75 * most) * len(ladders), 3.6), sharey=True,
                             squeeze=False)
    for ax, (env, rows) in zip(axes[0], ladders.items()):
        summaries = [rung_summary(r) for r in rows]
        keys = ["plan_success", *LOOP_PLANNERS]
        width = 0.8 / len(keys)
        for k, key in enumerate(keys):
            bars = ax.bar(np.arange(len(rows)) + (k - (len(keys) - 1) / 2) * width, [s.get(key, np.nan) for s in summaries],
                          width, label=key.replace("_", " ") if key == "plan_success" else f"{key} (closed loop)")
            paper = domain_settings(env).paper_success.get((key, "unseen"))
            if paper:   # the paper's unseen-task success of the same planner, for scale
                ax.axhline(paper[0], color=bars.patches[0].get_facecolor(), linestyle="--", linewidth=1)
        ax.set_xticks(range(len(rows)), [s["rung"] for s in summaries], rotation=30, ha="right", fontsize=8)
        ax.set_title(env)
    axes[0][0].set_ylabel("success (%)")
    axes[0][-1].legend(fontsize=8, title="dashed: the paper's", title_fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1))
    fig.tight_layout()
    return fig


def committed_rung(env: str, name: str) -> dict:
    """Committed rung `name` of `env`'s ladder; raises ValueError if it is not measured."""
    row = next((r for r in committed_rungs(env) if r["name"] == name), None)
    if row is None:
        raise ValueError(f"rung {name!r} of {env} is not measured yet: python -m hip_lite.report.ladder "
                         f"--env {env} --rung {name!r}")
    return row


def with_retry_probe(env: str, name: str, tasks: int = 50, seed: int = 0) -> dict:
    """Committed rung `name` with `retry_probe` of HiP with oracle subgoals (no f_phi choice involved) on `tasks`
    unseen tasks of `seed`, in one process. The released models must be the ones the rung was measured with."""
    row = committed_rung(env, name)
    began = time.time()
    domain = get_domain(env)
    probe = retry_probe(domain, make_planner("hip-oracle-subgoals", env), domain.sample_tasks("unseen", tasks, seed),
                        progress=True)
    return {**row, "retry_probe": {**probe, "tasks": tasks, "seed": seed, "seconds": round(time.time() - began, 1)}}


def with_success_by_subject(env: str, name: str) -> dict:
    """Committed rung `name` with its plan success split by what each subgoal moves (`success_by_subject`), for
    a rung measured before the split was: its plans drawn again (the same seeds give the same plans). Raises
    RuntimeError if they do not reach the committed plan success: the released models are not the rung's."""
    row = committed_rung(env, name)
    planned = _released_plans(env, row["cases"])
    again = float(np.mean(planned["outcomes"] == "done"))
    if not np.isclose(again, row["plan_success"]):
        raise RuntimeError(f"the released models plan {again:.2f} of rung {name!r}'s {row['cases']} subgoals, not its "
                           f"{row['plan_success']:.2f}: they are not the models it was measured with")
    return {**row, "success_by_subject": _by_subject(env, planned)}


def success_by_subject_lines(env: str, rows: list[dict], worst: int = 6) -> list[str]:
    """Plan success by what a subgoal moves on each of `env`'s rungs that split it: the `worst` subjects with two
    plans or more, and on object-arrange by the object's height (`success_by_height`)."""
    from hip_lite.visual import plan_evaluation as pe
    lines = []
    for row in rows:
        by = row.get("success_by_subject")
        if by is None or row.get("carried_from"):     # a task-level rung's plans are the rung before's
            continue
        lines.append(f"  rung '{row['name']}', {row['cases']} unseen subgoals, plan success by what the subgoal moves:")
        if env == "object-arrange":
            heights = pe.success_by_height(by, row.get("scene"))     # the objects' sizes in the rung's scene
            lines.append("    by height: " + "; ".join(f"{b} {d}/{n}" for b, (d, n) in heights.items()))
        weakest = sorted((kv for kv in by.items() if kv[1][1] >= 2), key=lambda kv: (kv[1][0] / kv[1][1], -kv[1][1]))
        lines.append("    weakest: " + "; ".join(f"{k} {d}/{n}" for k, (d, n) in weakest[:worst]))
    return lines


def selection_rows() -> dict:
    """The held-out rows f_phi's choices are scored on, as (tasks, seed, split): 50 unseen tasks, and the 100 seen
    tasks the refit head is validated on, drawn apart from every training set's."""
    from hip_lite.visual.grounding_refit import VALIDATION_SEED   # lazy, as in `_released_plans`: the video model
    return {"unseen": (50, 0, "unseen"), "held-out seen": (100, VALIDATION_SEED, "seen")}


def f_phi_selection(env: str) -> dict:
    """The released f_phi on `selection_rows()`: its choices with the LM's candidates, as HiP makes them
    (`subgoal_classifier.evaluate_selection`), and its scene head's readings (`scene_readings`)."""
    lm = language.load_released()
    model = tp.load_released(env, lm)
    text, out = tp.TextFeatures.of(model, lm), {}
    for name, (tasks, seed, split) in selection_rows().items():
        data = load_dataset(env, tasks, seed=seed, split=split)
        chosen = tp.evaluate_selection(model, text, LMProposer(lm, env), data, get_domain(env).num_candidates, seed)
        out[name] = {**{k: v for k, v in chosen.items() if k != "failures"},
                     **({"scene": tp.scene_readings(model, text, data)} if model.scene is not None else {})}
    return out


def selection_lines(rows: list[dict]) -> list[str]:
    """f_phi's choices on held-out rows, for each rung that recorded them (`--selection`)."""
    lines = []
    for row in rows:
        for name, r in (row.get("selection") or {}).items():
            lines.append(f"  rung '{row['name']}', {name} rows ({r['rows']}): valid next step {r['accuracy_lm_valid']:.1%}"
                         f" (exactly the oracle's {r['accuracy_lm']:.1%}), on tasks' first rows {r['first_rows_lm_valid']:.1%}")
    return lines


def with_seeds(env: str, name: str, seeds, workers: int = 1) -> dict:
    """Committed rung `name` with its closed loop run on `seeds` as well (those it lacks): plan success as it
    was, each planner's success and progress per seed, `completion_after` summed. The released models must
    be the ones the rung was measured with."""
    row = committed_rung(env, name)
    new = [s for s in seeds if s not in row["seeds"]]
    began = time.time()
    for planner, more in closed_loop(env, row["loop_tasks"], new, workers).items():
        loop = row["loop"][planner]
        loop["success"] += more["success"]
        loop["progress"] += more["progress"]
        for field in ("completion_after", "choices", "choices_after", "dead_ends_after"):   # a rung measured
            if field in loop:                                                               # before one lacks it
                loop[field] = summed(loop[field], more[field])
    return {**row, "seeds": row["seeds"] + new, "seconds": round(row["seconds"] + time.time() - began, 1)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m hip_lite.report.ladder", description="measure one rung of the ladder")
    parser.add_argument("--env", required=True)
    parser.add_argument("--rung", required=True)
    parser.add_argument("--tasks", type=int, default=50, help="unseen tasks per seed in the closed loop")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--add-seeds", action="store_true",
                        help="run the committed rung's closed loop on --seeds it lacks; its plan success stays")
    parser.add_argument("--retry-probe", action="store_true",
                        help="probe the committed rung's failed plans with oracle subgoals (--tasks, first of --seeds)")
    parser.add_argument("--selection", action="store_true",
                        help="score the released f_phi's choices on held-out rows into the committed rung")
    parser.add_argument("--by-subject", action="store_true",
                        help="split the committed rung's plan success by what each subgoal moves (plans again)")
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    scene = rung(args.rung).scene
    if active_scene() != scene:    # the scene is read at import: measure in a process built with it
        sys.exit(run_in_scene(scene, "hip_lite.report.ladder", argv))
    if args.by_subject:
        record(args.env, with_success_by_subject(args.env, args.rung))
        print("\n".join(success_by_subject_lines(args.env, [committed_rung(args.env, args.rung)])))
        return
    if args.selection:
        record(args.env, {**committed_rung(args.env, args.rung), "selection": f_phi_selection(args.env)})
        print("\n".join(selection_lines([committed_rung(args.env, args.rung)])))
        return
    if args.retry_probe:
        row = with_retry_probe(args.env, args.rung, args.tasks, args.seeds[0])
        record(args.env, row)
        print(f"{args.env} / {args.rung}: " + "; ".join(f"{k} {v}" for k, v in row["retry_probe"].items() if k != "probes"))
        return
    if args.add_seeds:
        row = with_seeds(args.env, args.rung, args.seeds, args.workers)
    else:
        row = measure(args.env, args.rung, args.tasks, tuple(args.seeds), args.workers)
    record(args.env, row)
    print(f"{args.env} / {args.rung}: plan success {row['plan_success']:.2f}, closed loop "
          + ", ".join(f"{p} {100 * np.mean(v['success']):.1f} %" for p, v in row["loop"].items()))


if __name__ == "__main__":
    main()
