"""The committed full-scale results: a notebook's closing block, and each notebook's headline across domains
beside the paper's numbers.

At full scale a notebook saves its result to figures/<name>.result.json (`commit_result`); at every scale
it then shows the committed one, or says which command makes it. Below full scale a run can so show the
committed full-scale numbers beside its own small ones (`committed_beside`).
"""
from __future__ import annotations

from typing import Callable

from hip_lite.core.figures import load_provenance, load_result, save_result
from hip_lite.core.scales import get_scale
from hip_lite.core.scene import CALIBRATED_DOMAINS, scene_of
from hip_lite.envs import get_domain
from hip_lite.planners.evaluation import do_nothing_success, percent_mean_and_stderr
from hip_lite.report.paper import PAPER_SECONDS_PER_SUBGOAL, paper_success
from hip_lite.visual.guidance import BEST_OF_8_SETTING, HIP_SETTING
from hip_lite.visual.video_metrics import FEATURES, video_measure


def reproduce_command(notebook: str) -> str:
    """The command that runs notebook `notebook` ("03") at full scale."""
    return f"python -m hip_lite reproduce --scale full --only {notebook}"


def commit_result(name: str, scale: str, data: Callable[[], dict], notebook: str, *, seeds, tasks,
                  label: str = "", **fields) -> dict | None:
    """A notebook's closing block: at full scale save `data()` as the committed result `name` (with its
    provenance: seeds, tasks, `fields`); then return the committed full-scale result, or, where there is
    none yet, print (after `label`) the command that makes it and return None."""
    if get_scale(scale).name == "full":
        save_result(data(), name, scale, seeds=seeds, tasks=tasks, **fields)
    committed = load_result(name, "full")
    if committed is None:
        print(f"{label}no full-scale result committed yet: run `{reproduce_command(notebook)}`")
    return committed


def committed_beside(name: str, scale: str) -> dict | None:
    """The committed full-scale result `name`, to show beside a smaller run's numbers; None at full scale
    (the run is that result) or where none is committed."""
    return None if get_scale(scale).name == "full" else load_result(name, "full")


def with_committed_history(curve: list[dict], name: str) -> list[dict]:
    """`with_earlier_points` of the committed result `name`'s training curve, marked with its commit; points
    whose video distance was measured in other features than this run's keep the rest of their numbers only."""
    result = load_result(name, "full") or {}
    committed = result.get("training_curve")
    if committed and result.get("video_features") != FEATURES:
        committed = [{k: v for k, v in p.items() if k != "video_distance"} for p in committed]
    return with_earlier_points(curve, committed, (load_provenance(name, "full") or {}).get("commit"))


def with_earlier_points(curve: list[dict], committed: list[dict] | None, commit: str | None) -> list[dict]:
    """`curve` preceded by the points of a committed curve below its first step, each marked with the
    commit that measured it (a point already marked keeps its mark). A machine whose cache lacks a
    model's early snapshots (only every fourth ships, and paint-block's only from 32,000 steps) so
    keeps the whole training history in the result it commits."""
    if not curve or not committed:
        return curve
    first = min(p["step"] for p in curve)
    return [{"measured_at": commit, **p} for p in committed if p["step"] < first] + curve


def visual_planning_lines(committed: dict, env: str) -> list[str]:
    """Notebook 03's committed full-scale numbers for `env`, as lines to print: its guided plans beside
    the references, beside the first (ungrounded) release where that has a committed result too, and the
    sampling time beside the paper's."""
    hip = committed["settings"][HIP_SETTING]
    key, shuffled, label = video_measure(committed)
    still = committed["still_" + key]
    lines = [f"full scale, {committed['cases']} unseen-task subgoals: {label} {hip[key]:.2f} "
             f"(shuffled real frames {committed[shuffled]:.2f}, still first frame {still:.2f}), "
             f"final-frame error {hip['final_frame_error']:.1f} (still first frame {committed['still_final_frame_error']:.1f}), "
             f"plan success {hip['plan_success']:.2f}"]
    if "pick_error_cm" in hip:
        lines.append(f"pick / place error {hip['pick_error_cm']:.1f} / {hip['place_error_cm']:.1f} cm "
                     f"(another case's oracle trajectory: {hip['shuffled_pick_error_cm']:.1f} / {hip['shuffled_place_error_cm']:.1f} cm)")
    first = load_result(f"visual_planning_{env}_ungrounded", "full")
    if first is not None:     # the first release, before grounding (its committed result)
        was = first["settings"][HIP_SETTING]
        lines.append(f"{'':<28}{'first release (ungrounded)':>28}{'grounded (released)':>22}")
        rows = [("plan_success", "plan success"), ("pick_error_cm", "pick error (cm)"),
                ("place_error_cm", "place error (cm)"), ("final_frame_error", "final-frame error")]
        if video_measure(first)[0] == key:     # the two runs scored their videos the same way
            rows.insert(3, (key, label))
        for k, name in rows:
            lines.append(f"  {name:<26}{was[k]:>28.2f}{hip[k]:>22.2f}")
    lines.append(f"sampling time per subgoal (25 DDIM steps, this machine's CPU): "
                 f"{committed['seconds_per_subgoal']['25']:.2f} s; paper {PAPER_SECONDS_PER_SUBGOAL} s on a GPU")
    return lines


def visual_planning_summary(env_names, steps: int = 25) -> list[dict]:
    """Notebook 03's headline numbers at full scale, one row per domain with a committed result
    (`figures/visual_planning_<env>.result.json`): plan success (one draw, and best of 8), the video score
    beside shuffled real trajectories' (`video_measure`: which one the run recorded), final-frame error
    beside a still video, sampling time with `steps` DDIM steps (the planner's default) against the
    paper's 7.32 s on a GPU."""
    rows = []
    for env in env_names:
        result = load_result(f"visual_planning_{env}", "full")
        if result is None:
            continue
        hip = result["settings"][HIP_SETTING]
        key, shuffled, label = video_measure(result)
        rows.append({"env": env, "cases": result["cases"], "model_steps": result["training_curve"][-1]["step"],
                     "plan_success": hip["plan_success"],
                     "best_of_8": result["settings"].get(BEST_OF_8_SETTING, {}).get("plan_success"),
                     "video_measure": label, "video_score": hip[key], "shuffled_video_score": result[shuffled],
                     "final_frame_error": hip["final_frame_error"],
                     "still_final_frame_error": result["still_final_frame_error"],
                     "seconds_per_subgoal": result["seconds_per_subgoal"][str(steps)],
                     "paper_seconds_per_subgoal": result["paper_seconds_per_subgoal"]})
    return rows


def do_nothing_floor(env: str, split: str, tasks: int, seeds) -> tuple[float, float]:
    """The success of doing nothing (`evaluation.do_nothing_success`) on `tasks` tasks of `split` per seed, in %
    as (mean, standard error over seeds): the floor beside a success rate of the same tasks."""
    return percent_mean_and_stderr([do_nothing_success(env, split, tasks, seed=s) for s in seeds])


def hip_summary(env_names) -> list[dict]:
    """Notebook 05's headline at full scale (`success_summary` of `figures/hip_<env>.result.json`)."""
    return success_summary(env_names, "hip")


def success_summary(env_names, result: str) -> list[dict]:
    """A closed-loop notebook's headline at full scale, one row per domain and planner with a committed result
    (`figures/<result>_<env>.result.json`): success in % on each split as (mean, standard error over seeds),
    beside the paper's (None where it reports none), and, for a domain whose success can hold in part at
    the start (kitchen-tasks), the do-nothing floor on the result's own seeds and tasks (`do_nothing_<split>`)."""
    rows = []
    for env in env_names:
        committed, provenance = load_result(f"{result}_{env}", "full"), load_provenance(f"{result}_{env}", "full")
        floors = {}
        for planner, by_split in (committed or {}).get("success", {}).items():
            row = {"env": env, "planner": planner, "scene": measured_scene(provenance, env)}
            for split, values in by_split.items():
                row[split], row[f"paper_{split}"] = percent_mean_and_stderr(values), paper_success(planner, env, split)
                if get_domain(env).starts_partly_done:
                    if split not in floors:
                        floors[split] = do_nothing_floor(env, split, provenance["tasks"][split], provenance["seeds"])
                    row[f"do_nothing_{split}"] = floors[split]
            rows.append(row)
    return rows


def measured_scene(provenance: dict | None, env: str) -> str | None:
    """The scene a committed result of `env` was measured in: its record's, or for a paint-block / object-arrange
    result recorded before records named one, the legacy scene (the default then); None for kitchen-tasks."""
    if env not in CALIBRATED_DOMAINS:
        return None
    return (provenance or {}).get("scene", "legacy")


def success_lines(rows: list[dict]) -> list[str]:
    """`success_summary` rows as a fixed-width table: ours on each split, the paper's, the do-nothing floor; a
    domain measured in another scene than this process builds is marked with it."""
    fmt = lambda v: f"{v[0]:5.1f} +- {v[1]:4.1f}" if v else "-"
    labels = [r["env"] + (f" ({r['scene']})" if r.get("scene") not in (None, scene_of(r["env"])) else "") for r in rows]
    width = max([16] + [len(label) + 2 for label in labels])
    lines = [f"{'domain':<{width}}{'planner':<22}{'seen':>14}{'unseen':>14}   paper seen / unseen       "
             "do nothing seen / unseen"]
    for r, label in zip(rows, labels):
        lines.append(f"{label:<{width}}{r['planner']:<22}{fmt(r.get('seen')):>14}{fmt(r.get('unseen')):>14}   "
                     f"{fmt(r.get('paper_seen'))} / {fmt(r.get('paper_unseen'))}"
                     + (f"   {fmt(r.get('do_nothing_seen'))} / {fmt(r.get('do_nothing_unseen'))}"
                        if "do_nothing_unseen" in r else ""))
    return lines
