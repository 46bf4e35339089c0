"""What the ladder's rungs cost, and what the points left to the paper would cost (notebook 05).

Each rung is priced in training minutes per point of the level it changed (hip for a rung that changed f_phi
alone, hip with oracle subgoals for the others); the points left per level are priced at that level's last rung
of more data or training of the same models (`ladder.Rung.scales`). Data generation is not counted.
"""
from __future__ import annotations

from hip_lite.envs import domain_settings
from hip_lite.report.ladder import rung_summary, rungs_of


def added_minutes(before: dict, after: dict, anew: bool = False) -> float:
    """Training minutes a rung's models added to the rung before's: a model trained on, the minutes it added; one
    trained anew (its record restarted: fewer minutes than before, or every model of a rung that `retrains`),
    all of its own."""
    added = 0.0
    for name, minutes in after.items():
        was = before.get(name)
        if minutes is not None and minutes != was:
            added += minutes if anew or was is None or minutes < was else minutes - was
    return added


def rung_costs(env: str, rows: list[dict]) -> list[dict]:
    """Each measured rung after the first: the points (of %) it moved hip and hip with oracle subgoals, mean over
    its seeds; the training minutes its models added (`added_minutes`; data generation not counted); whether it
    changed f_phi alone (the task level) and whether it is more data or training of the same models (`scales`)."""
    names = [r.name for r in rungs_of(env)]
    out = []
    for before, after in zip(rows, rows[1:]):
        b, a = rung_summary(before), rung_summary(after)
        between = rungs_of(env)[names.index(before["name"]) + 1:names.index(after["name"]) + 1]
        changed = [m for m, minutes in after["training_minutes"].items() if minutes != before["training_minutes"].get(m)]
        span = a["rung"] if len(between) == 1 else f"{between[0].name} .. {a['rung']}"   # rungs measured together
        out.append({"rung": span, "hip": a["hip"] - b["hip"],
                    "oracle subgoals": a["hip-oracle-subgoals"] - b["hip-oracle-subgoals"],
                    "minutes": added_minutes(before["training_minutes"], after["training_minutes"],
                                             anew=any(r.retrains for r in between)),
                    "task_level": bool(changed) and all(m.startswith("subgoal_classifier") for m in changed),
                    "scales": all(r.scales for r in between)})
    return out


def cost_lines(env: str, rows: list[dict]) -> list[str]:
    """What each rung's points cost in training minutes (per point of the level it changed: hip for f_phi, hip
    with oracle subgoals for the rest), and the points left to the paper per level, with what they would cost if
    every further point came at the rate of that level's last rung of more data or training (`Rung.scales`) that
    raised it (a later one that did not is named beside it): an extrapolation, and a hopeful one, since returns
    fall as a model nears what its data can teach. The task level's points are those f_phi still loses (hip with
    oracle subgoals minus hip); the video and action levels', those HiP with oracle subgoals lacks of the paper's."""
    costs = rung_costs(env, rows)
    w = max([36] + [len(c["rung"]) + 2 for c in costs])    # the rung column fits the longest name
    lines = [f"  {'rung':<{w}}{'hip':>8}{'oracle subgoals':>17}{'training min added':>20}{'min per point':>15}"]
    for c in costs:
        gain = c["hip"] if c["task_level"] else c["oracle subgoals"]
        per = f"{c['minutes'] / gain:.1f}" if gain > 0 else "-"
        lines.append(f"  {c['rung']:<{w}}{c['hip']:>+7.1f} {c['oracle subgoals']:>+15.1f} {c['minutes']:>19.0f}{per:>15}")
    if not costs:
        return lines
    last, paper = rung_summary(rows[-1]), domain_settings(env).paper_success[("hip-oracle-subgoals", "unseen")][0]
    levels = (("task level (f_phi)", True, "hip", last["hip-oracle-subgoals"] - last["hip"]),
              ("video and action levels", False, "oracle subgoals", paper - last["hip-oracle-subgoals"]))
    for level, task_level, key, left in levels:
        scaled = [c for c in costs if c["task_level"] == task_level and c["scales"] and c["minutes"] > 0]
        paid = [c for c in scaled if c[key] > 0]
        if paid:
            rate = paid[-1]["minutes"] / paid[-1][key]
            cost = f"at rung '{paid[-1]['rung']}''s rate ({rate:.1f} min a point) ~{left * rate:.0f} training minutes"
        else:
            cost = "no rung of more data or training has raised this level yet"
        if paid and scaled[-1] is not paid[-1]:   # the latest such rung bought nothing: the rate is a hopeful one
            later = scaled[-1]
            cost += f" (the later rung '{later['rung']}' moved it {later[key]:+.1f} in {later['minutes']:.0f} min)"
        lines.append(f"  left at the {level}: {max(left, 0):.1f} points; {cost}")
    return lines
