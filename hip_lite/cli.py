"""The command line: `python -m hip_lite reproduce | evaluate | demo`.

Bad input (unknown env, planner, split, scale or goal text) exits with status 2 and one line on
stderr, without a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise ValueError(message)


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m hip_lite", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rep = sub.add_parser("reproduce", help="run the notebooks in order with papermill")
    rep.add_argument("--scale", default="ci")
    rep.add_argument("--only", nargs="+", metavar="NN", help="notebook number prefixes, e.g. 00 03")
    rep.add_argument("--out", help="folder for executed notebooks (default runs/<scale>/notebooks)")
    rep.add_argument("--force", action="store_true", help="rerun notebooks that are up to date")

    ev = sub.add_parser("evaluate", help="closed-loop evaluation in the simulator")
    ev.add_argument("--env", required=True)
    ev.add_argument("--planner", required=True)
    ev.add_argument("--split", default="unseen")
    ev.add_argument("--tasks", type=int, default=20)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--scale", default="ci")
    ev.add_argument("--workers", type=int, default=1)
    ev.add_argument("--json", action="store_true", help="print one JSON object")

    demo = sub.add_parser("demo", help="plan and execute one task, write an animation")
    demo.add_argument("--env", required=True)
    demo.add_argument("--planner", default="oracle")
    demo.add_argument("--goal", help="goal text (default: a random unseen task)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="runs/demo.gif")
    return parser


def _evaluate(args) -> None:
    from hip_lite.evaluation import evaluate

    if args.tasks < 1:
        raise ValueError("--tasks must be at least 1")
    report = evaluate(args.env, args.planner, args.split, args.tasks, args.seed, args.scale, args.workers)
    if args.json:
        print(json.dumps(report))
        return
    print(f"{report['planner']} on {report['env']} ({report['split']}, {report['tasks']} tasks, seed "
          f"{report['seed']}): success rate {report['success_rate']:.3f}")
    for name, t in report["timing"].items():
        print(f"  {name:<20} {t['mean_s']:.4f} s per call, {t['calls']} calls")


def _demo(args) -> None:
    from hip_lite.visualize import episode_animation, write_gif
    from hip_lite.envs import get_domain
    from hip_lite.episodes import run_episode
    from hip_lite.planners import make_planner

    domain = get_domain(args.env)
    planner = make_planner(args.planner)
    task = domain.task_from_goal(args.goal, args.seed) if args.goal else domain.sample_tasks("unseen", 1, args.seed)[0]
    with domain.make_env() as env:
        result = run_episode(domain, env, planner, task, record=True)
    path = write_gif(episode_animation(result.clips, result.goal), args.out)
    print(f"goal: {result.goal}\nsubgoals: {len(result.subgoals)}, success: {result.success:.2f}\nwrote {path}")


def main(argv: list[str] | None = None) -> int:
    try:
        args = _build_parser().parse_args(argv)
        if args.command == "reproduce":
            from hip_lite.notebook_runner import reproduce

            reproduce(args.scale, args.only, args.out, args.force)
        elif args.command == "evaluate":
            _evaluate(args)
        else:
            _demo(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
