"""Does pretraining on the corpus make the video model data-efficient? Notebook 07's study.

For each fraction of D_video's train tasks (`STUDY`) and seed, two runs of the domain's video model with one
budget of steps: from random weights ("scratch") and from the corpus-pretrained noise model ("corpus",
`hip_lite.visual.pretraining`). Each is scored on notebook 03's unseen subgoals, planned as HiP plans (the released
autoencoder, g_psi and pick / place head around it): plan success through the released p_psi, and the video
distance to the oracle's own trajectories (`visual.video_metrics`; lower is better, 1 is chance), our stand-in
for the paper's FVD.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from tqdm.auto import tqdm

from hip_lite.action import inverse_dynamics
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.parallel import progress_enabled
from hip_lite.core.scales import get_scale
from hip_lite.task import language
from hip_lite.visual import plan_evaluation as pe
from hip_lite.visual import pretraining
from hip_lite.visual.noise_model import DiffusionConfig, diffusion_config
from hip_lite.visual.video_diffusion import train_diffusion
from hip_lite.visual.video_metrics import frame_encoder
from hip_lite.visual.video_planner import VideoPlanner

STARTS = ("scratch", "corpus")


@dataclass(frozen=True)
class StudyConfig:
    fractions: tuple[float, ...]   # of the scale's train tasks (the paper's 100, 75 and 50 % of its videos)
    steps: int                     # finetuning steps of every run: one budget, whatever the data
    seeds: tuple[int, ...]         # each run once per seed (its initialisation and its batches)
    case_tasks: int                # unseen tasks whose subgoals are the test cases
    cases: int                     # test cases scored per run (drawn from those tasks' subgoals)


STUDY = {
    "ci": StudyConfig(fractions=(1.0, 0.5), steps=40, seeds=(0,), case_tasks=2, cases=4),
    # kitchen-tasks' video model planned 0.80 of these subgoals after 2,000 steps from scratch on all its data
    "full": StudyConfig(fractions=(1.0, 0.75, 0.5), steps=2000, seeds=(0, 1), case_tasks=50, cases=100),
}


def study_config(scale: str) -> StudyConfig:
    """The study's fractions and budget at `scale` (`ci` or `full`)."""
    return STUDY[get_scale(scale).name]


def run_config(env: str, start: str, fraction: float, scale: str, seed: int = 0) -> DiffusionConfig:
    """The run of `start` on the first `fraction` of the scale's train tasks, D_video as its video model's (no grown
    or recovery clips), for the study's budget."""
    if start not in STARTS:
        raise ValueError(f"unknown start {start!r}; valid starts: {', '.join(STARTS)}")
    base = diffusion_config(env, scale)
    return replace(base, train_tasks=max(1, round(fraction * base.train_tasks)), steps=study_config(scale).steps,
                   seed=seed, extra_tasks=0, recovery_tasks=0, start="scratch" if start == "scratch" else "init")


def pretrained(env: str, scale: str, autoencoder, lm, workers: int = 1, cache: ArtifactCache | None = None):
    """The corpus-pretrained noise model the "corpus" runs start from (a `TrainResult`): at `full` scale the
    released one (trained on first use where none is), below it that scale's own run (its network is that
    scale's, smaller than a released one)."""
    return pretraining.train_pretraining(pretraining.pretrain_config(env, scale), autoencoder, lm, workers=workers,
                                         cache=cache)


def finetune(env: str, start: str, fraction: float, scale: str, planner: VideoPlanner, init_state: dict | None,
             seed: int = 0, workers: int = 1, cache: ArtifactCache | None = None):
    """One run of the study (resumable, cached), reading `planner`'s autoencoder and text encoder."""
    cfg = run_config(env, start, fraction, scale, seed)
    return train_diffusion(cfg, planner.autoencoder, planner.tokens.lm, workers=workers, cache=cache,
                           init_state=init_state if start == "corpus" else None)


def test_cases(env: str, scale: str) -> list:
    """The study's unseen subgoals: `cases` of those of `case_tasks` unseen tasks, in a fixed random order."""
    study = study_config(scale)
    return pe.drawn_cases(env, study.case_tasks, study.cases)


def run_study(env: str, scale: str, workers: int = 1, progress: bool = False) -> dict:
    """Every (start, fraction, seed) run, trained or loaded, scored on `test_cases`: {"rows": one per run,
    "pretraining": the pretrained model's loss curve, corpus size and training seconds, "cases", "steps"}.
    With `progress`, a bar counts the runs."""
    study, lm = study_config(scale), language.load_released()
    planner = VideoPlanner.released(env, lm)
    p_psi = inverse_dynamics.load_released(env, "resnet")
    cases, features = test_cases(env, scale), frame_encoder()
    base = pretrained(env, scale, planner.autoencoder, lm, workers)
    init = pretraining.ema_state(base.model)
    runs = [(s, f, seed) for seed in study.seeds for f in study.fractions for s in STARTS]
    rows = []
    for start, fraction, seed in tqdm(runs, desc=f"video pretraining study {env}",
                                      disable=not (progress and progress_enabled())):
        run = finetune(env, start, fraction, scale, planner, init, seed, workers)
        as_hip = VideoPlanner(planner.autoencoder, run.model, planner.tokens, planner.classifier,
                              pick_place_head=planner.pick_place_head)
        m = pe.evaluate_plans(as_hip, env, cases, p_psi, features, seed=seed)
        rows.append({"start": start, "fraction": fraction, "seed": seed, "train_tasks": run.model.cfg.train_tasks,
                     "plan_success": m["plan_success"], "video_distance": m["video_distance"],
                     "first_loss": float(np.mean(run.log.losses[:20])), "last_loss": float(np.mean(run.log.losses[-20:])),
                     "train_seconds": round(run.log.seconds[-1], 1)})
    return {"rows": rows, "cases": len(cases), "steps": study.steps,
            "pretraining": {**base.log.curve(), "corpus_clips": pretraining.pretrain_config(env, scale).corpus_clips,
                            "train_seconds": round(base.log.seconds[-1], 1)}}


def by_fraction(rows: list[dict], start: str, metric: str) -> tuple[list[float], list[float], list[float]]:
    """(fractions, mean, standard error over seeds) of one start's `metric`, by fraction."""
    fractions = sorted({r["fraction"] for r in rows if r["start"] == start})
    values = [[r[metric] for r in rows if r["start"] == start and r["fraction"] == f] for f in fractions]
    return (fractions, [float(np.mean(v)) for v in values],
            [float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0 for v in values])


def gaps(rows: list[dict]) -> dict[float, dict[str, float]]:
    """Per fraction, what the corpus start gains over scratch (mean over seeds): plan success (higher is better)
    and video distance (lower is better), each as a gain (> 0: pretraining helped)."""
    out = {}
    for metric, sign in (("plan_success", 1.0), ("video_distance", -1.0)):
        (fractions, corpus, _), (_, scratch, _) = by_fraction(rows, "corpus", metric), by_fraction(rows, "scratch", metric)
        for f, c, s in zip(fractions, corpus, scratch):
            out.setdefault(f, {})[metric] = sign * (c - s)
    return out


def figure(result: dict, env: str):
    """The paper's figure, ours: plan success and video distance against the fraction of D_video, per start."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3))
    for ax, metric, label in zip(axes, ("plan_success", "video_distance"),
                                 ("plan success (higher is better)", "video distance (lower is better, 1: chance)")):
        for start, colour in zip(STARTS, ("tab:gray", "tab:blue")):
            x, mean, se = by_fraction(result["rows"], start, metric)
            ax.errorbar([100 * f for f in x], mean, yerr=se, marker="o", capsize=3, color=colour,
                        label="pretrained on the corpus" if start == "corpus" else "from scratch")
        ax.set(xlabel="% of D_video's train tasks", title=label)
        ax.invert_xaxis()
    axes[0].set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{env}: the video model finetuned {result['steps']:,} steps per run, scored on {result['cases']} "
                 f"unseen subgoals", fontsize=10)
    fig.tight_layout()
    return fig


def main(argv=None) -> None:
    """Train (or resume) the pretrained model and every run of the study for one domain ahead of notebook 07, and
    print its table."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m hip_lite.report.video_pretraining",
                                     description="run notebook 07's video pretraining study for one domain")
    parser.add_argument("--env", default="kitchen-tasks")
    parser.add_argument("--scale", default="full")
    parser.add_argument("--workers", type=int, default=1, help="processes for dataset generation")
    args = parser.parse_args(argv)
    result = run_study(args.env, args.scale, args.workers, progress=True)
    for r in result["rows"]:
        print(f"{r['start']:>8} {100 * r['fraction']:5.0f} % (seed {r['seed']}): plan success {r['plan_success']:.2f}, "
              f"video distance {r['video_distance']:.3f}, loss {r['first_loss']:.3f} -> {r['last_loss']:.3f}, "
              f"{r['train_seconds']:.0f} s of training")


if __name__ == "__main__":
    main()
