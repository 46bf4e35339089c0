"""The command line: `python -m hip_lite reproduce | evaluate | train | demo`.

Bad input (unknown env, planner, split, scale or goal text) exits with status 2 and one line on
stderr, without a traceback; Ctrl-C (or SIGTERM) exits with 128 + the signal's number and one line
(`train` checkpoints first). Set HIP_LITE_DEBUG=1 to see the traceback instead.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from pathlib import Path

from hip_lite.core.figures import RUNS_ENV_VAR
from hip_lite.core.scales import get_scale
from hip_lite.core.weights import WeightsError, weights_dir

# What an interrupt left behind, by command (`train` interrupted in its training loop says more).
_INTERRUPTED = {
    "train": "nothing was lost (finished datasets stay cached); rerun the same command to continue",
    "evaluate": "nothing was written; rerun the command to evaluate",
    "reproduce": "the notebook in progress was discarded, finished ones are kept; rerun the same command to continue",
    "demo": "no GIF was written",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise ValueError(message)


def _valid_names() -> dict[str, str]:
    """The valid values of each option, for --help (imported only then: the registries import torch)."""
    from hip_lite.core.scales import SCALES
    from hip_lite.envs import DOMAINS, SPLITS
    from hip_lite.models import TRAINABLE
    from hip_lite.planners import PLANNERS

    return {k: ", ".join(v) for k, v in dict(envs=DOMAINS, planners=PLANNERS, splits=SPLITS, scales=SCALES,
                                               models=TRAINABLE).items()}


def _build_parser(names: dict[str, str] | None = None) -> argparse.ArgumentParser:
    """The parser; with `names` (from `_valid_names`), each option's help lists its valid values."""
    n = names or dict.fromkeys(["envs", "planners", "splits", "scales", "models"], "see --help")
    epilog = "\n".join(f"{k}: {v}" for k, v in names.items()) if names else None
    parser = _Parser(prog="python -m hip_lite", description=__doc__.splitlines()[0], epilog=epilog,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    rep = sub.add_parser("reproduce", help="run the notebooks in order with papermill")
    rep.add_argument("--scale", default="ci", help=f"default: ci; one of {n['scales']}")
    rep.add_argument("--only", nargs="+", metavar="NN", help="notebook number prefixes, e.g. 00 03")
    rep.add_argument("--out", help="folder for executed notebooks (default runs/<scale>/notebooks)")
    rep.add_argument("--force", action="store_true", help="rerun notebooks that are up to date")
    rep.add_argument("--env", nargs="+", metavar="ENV",
                     help=f"at full scale, the domains that per-domain notebooks (03, 05) run for (default: all of {n['envs']})")

    ev = sub.add_parser("evaluate", help="closed-loop evaluation in the simulator")
    ev.add_argument("--env", required=True, help=f"one of {n['envs']}")
    ev.add_argument("--planner", required=True, help=f"one of {n['planners']}")
    ev.add_argument("--split", default="unseen", help=f"default: unseen; one of {n['splits']}")
    ev.add_argument("--tasks", type=int, help="tasks to evaluate (default: the scale's eval_tasks)")
    ev.add_argument("--seed", type=int, default=0, help="which tasks are drawn; default 0")
    ev.add_argument("--scale", default="ci", help=f"default: ci; one of {n['scales']}")
    ev.add_argument("--workers", type=int, default=1, help="processes running episodes; default 1")
    ev.add_argument("--json", action="store_true", help="print one JSON object")

    tr = sub.add_parser("train", help="train one model resumably into the artifact cache")
    tr.add_argument("model", help=f"one of {n['models']}")
    tr.add_argument("--env", required=True, help=f"one of {n['envs']}")
    tr.add_argument("--scale", default="full", help=f"default: full; one of {n['scales']}")
    tr.add_argument("--minutes", type=float, help="stop (with a checkpoint) after this long; rerun to continue")
    tr.add_argument("--workers", type=int, default=2, help="processes for dataset generation")
    tr.add_argument("--release", action="store_true", help="when done at full scale, write hip_lite/weights/")
    tr.add_argument("--retrain", action="store_true",
                    help="do not start from the released weights (e.g. corrupt ones): train from scratch")

    demo = sub.add_parser("demo", help="plan and execute one task, write an animation")
    demo.add_argument("--env", required=True, help=f"one of {n['envs']}")
    demo.add_argument("--planner", default="hip",
                      help=f"default: hip (Algorithm 1 with the released models); one of {n['planners']}")
    demo.add_argument("--goal", help="goal text (default: the unseen task that --seed draws, the same one for the "
                                       "same seed)")
    demo.add_argument("--seed", type=int, default=0, help="the layout (and, without --goal, the task); default 0")
    demo.add_argument("--out", help="GIF path (default: runs/demo.gif)")
    return parser


def _evaluate(args) -> None:
    from hip_lite.planners.evaluation import evaluate   # lazy: fast start

    tasks = get_scale(args.scale).eval_tasks if args.tasks is None else args.tasks
    _require(tasks >= 1, "--tasks must be at least 1")
    _require(args.seed >= 0, "--seed must be non-negative")
    _require(args.workers >= 1, "--workers must be at least 1")
    report = evaluate(args.env, args.planner, args.split, tasks, args.seed, args.scale, args.workers, progress=True)
    if args.json:
        print(json.dumps(report))
        return
    print(f"{report['planner']} on {report['env']} ({report['split']}, {report['tasks']} tasks, seed "
          f"{report['seed']}): success rate {report['success_rate']:.3f}, progress rate {report['progress_rate']:.3f} "
          f"(the oracle's subgoals reached), subgoals completed {report['subgoals_completed']} of "
          f"{report['subgoals_attempted']} attempted")
    for name, t in report["timing"].items():
        print(f"  {name:<20} {t['mean_s']:.4f} s per call, {t['calls']} calls")


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def _train(args) -> None:
    from hip_lite.envs import get_domain   # lazy: fast start
    from hip_lite.core import distributed   # lazy: fast start
    from hip_lite.models import train_model

    _require(args.minutes is None or (math.isfinite(args.minutes) and args.minutes > 0),
             f"--minutes must be a positive number of minutes, not {args.minutes}")
    _require(args.workers >= 1, "--workers must be at least 1")
    _require(not args.release or get_scale(args.scale).name == "full",
             "--release writes full-scale weights only; drop it, or train with --scale full")
    get_domain(args.env)
    result = train_model(args.model, args.env, args.scale, args.minutes, args.workers, args.release, args.retrain)
    if not distributed.is_writer():   # under torchrun: rank 0 reports for all
        return
    state = "done" if result.done else "stopped early (rerun the same command to continue)"
    if result.from_release:
        state = (f"the released weights in {weights_dir()} match this model, nothing to train "
                 f"(--retrain trains it from scratch)")
    print(f"{args.model} on {args.env} at scale {args.scale}: step {result.log.steps_done}, "
          f"last loss {result.log.smoothed()[-1]:.4f}, {state}")


def _demo(args) -> None:
    from hip_lite import api   # lazy: fast start
    from hip_lite.envs import get_domain

    _require(args.seed >= 0, "--seed must be non-negative")
    _require(args.goal is None or args.goal.strip() != "",
             "--goal is empty; give a goal text, or leave --goal out for the unseen task --seed draws")
    out = args.out or os.path.join(os.environ.get(RUNS_ENV_VAR, "runs"), "demo.gif")
    _check_gif_path(out)
    if args.goal is not None:   # a goal the domain cannot read is refused before the planner's models load
        get_domain(args.env).task_from_goal(args.goal, args.seed)
    episode = api.load(args.env, args.planner).run(args.goal, args.seed)
    path = episode.save_gif(out)
    print(f"goal: {episode.goal}\nplanner: {args.planner}\nsubgoals: {len(episode.subgoals)}, "
          f"success: {episode.success:.2f}\nwrote {path}")


def _check_gif_path(out: str) -> None:
    """Refuse an output path that write_gif would fail on, before the episode runs."""
    path = Path(out)
    if path.is_dir() or out.endswith(("/", os.sep)):
        raise ValueError(f"--out {out} is a folder; give a file name, e.g. --out {path / 'demo.gif'}")
    if path.suffix.lower() != ".gif":
        raise ValueError(f"--out {out} does not end in .gif (the demo writes a GIF), e.g. --out {path.with_suffix('.gif')}")
    folder = next(p for p in path.absolute().parents if p.exists())   # the nearest that exists
    if not folder.is_dir():
        raise ValueError(f"--out {out} lies under {folder}, which is a file, not a folder")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"--out {out}: no permission to write in {folder}")


class _Terminated(KeyboardInterrupt):
    signum = signal.SIGTERM


def _on_sigterm(signum, frame):
    raise _Terminated   # unwinds like Ctrl-C: temp files are removed, pools stopped, one line printed


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = None
    if argv is None and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:   # the real command line
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        argv = sys.argv[1:] if argv is None else argv
        wants_help = not argv or "-h" in argv or "--help" in argv
        parser = _build_parser(_valid_names() if wants_help else None)
        if not argv:   # no command: the usage and the commands, not only "arguments are required"
            parser.print_help()
            return 2
        args = parser.parse_args(argv)
        if args.command == "reproduce":
            from hip_lite.report.notebook_runner import reproduce   # lazy: fast start

            reproduce(args.scale, args.only, args.out, args.force, args.env)
        elif args.command == "evaluate":
            _evaluate(args)
        elif args.command == "train":
            _train(args)
        else:
            _demo(args)
    except (ValueError, WeightsError, OSError) as exc:
        if os.environ.get("HIP_LITE_DEBUG"):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        if os.environ.get("HIP_LITE_DEBUG"):
            raise
        print(f"interrupted: {str(exc) or _INTERRUPTED.get(getattr(args, 'command', None), 'nothing was run')}",
              file=sys.stderr)
        return 128 + getattr(exc, "signum", signal.SIGINT)
    return 0
