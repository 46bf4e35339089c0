"""How many labelled trajectories p_psi needs, by where its encoder starts: the inverse-dynamics pretraining study.

The paper finetunes a VC-1-initialised ViT-B, a scratch ViT-B and a scratch ResNet-18 on growing numbers of
labelled robot trajectories and finds the pretrained ViT with 1K trajectories as good as the scratch one with
10K. Here the three starts (`STARTS`) are our small ViT from random weights, the same ViT from the
corpus-pretrained MAE (`hip_lite.action.pretraining`), and our small ResNet; each is finetuned with one budget (the same
steps of the same batch, whatever the data) on the first n subgoal clips of D_inv for every n of `sizes`, and
scored on held-out clips of unseen tasks (`inverse_dynamics.state_errors`) and by the replay check (the
oracle's rendered rollout as the video plan, actions from the model: `planners.replay`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from hip_lite.action import pretraining
from hip_lite.action.encoders import EncoderConfig
from hip_lite.action.inverse_dynamics import InverseDynamicsConfig, state_errors, train_inverse_dynamics
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.parallel import progress_enabled
from hip_lite.core.scales import get_scale
from hip_lite.envs import get_domain
from hip_lite.envs.datasets import OracleDataset, load_dataset
from hip_lite.planners.episodes import run_episode
from hip_lite.planners.replay import ReplayPlanner

# start -> (encoder, released weights it starts from; None: random)
STARTS = {"vit": ("vit", None), "vit-mae": ("vit", pretraining.WEIGHTS), "resnet": ("resnet", None)}


@dataclass(frozen=True)
class StudyConfig:
    sizes: tuple[int, ...]      # labelled trajectories (subgoal clips of T frames) per finetuning run
    steps: int                  # finetuning steps of every run: one budget, whatever the data
    batch_size: int
    lr: float
    replay_tasks: int           # unseen tasks of each run's replay check
    heldout_trajectories: int   # unseen clips the state error is measured on (the paper's 100)


STUDY = {
    "ci": StudyConfig(sizes=(16, 64), steps=60, batch_size=32, lr=1e-3, replay_tasks=1, heldout_trajectories=40),
    # the paper's range (its 10K is our largest); 1,500 steps of 64 frames: 0.6 epochs of the largest set
    # and 60 of the smallest
    "full": StudyConfig(sizes=(100, 300, 1000, 3000, 10_000), steps=1500, batch_size=64, lr=3e-4, replay_tasks=10,
                        heldout_trajectories=100),
}


def study_config(scale: str) -> StudyConfig:
    """The study's sizes and budget at `scale` (`ci` or `full`)."""
    return STUDY[get_scale(scale).name]


def tasks_for(env: str, clips: int, seed: int = 0, split: str = "seen") -> int:
    """The fewest tasks of a dataset of `split` (`load_dataset`) whose oracle runs give `clips` subgoal clips (one
    per subgoal of a task's plan)."""
    domain, n = get_domain(env), max(1, clips // 2)
    while True:
        lengths = np.cumsum([len(domain.plan_of(t)) for t in domain.sample_tasks(split, n, seed, purpose="train")])
        if lengths[-1] >= clips:
            return int(np.searchsorted(lengths, clips) + 1)
        n *= 2


def run_config(env: str, start: str, clips: int, scale: str, seed: int = 0) -> InverseDynamicsConfig:
    """The finetuning run of `start` on the first `clips` clips: D_inv is drawn from enough tasks for the largest
    size (at least the scale's own), so every size reads a prefix of the same dataset."""
    if start not in STARTS:
        raise ValueError(f"unknown start {start!r}; valid starts: {', '.join(STARTS)}")
    study, (encoder, init) = study_config(scale), STARTS[start]
    tasks = max(get_scale(scale).train_tasks, tasks_for(env, max(study.sizes), seed))
    return InverseDynamicsConfig(env=env, encoder=EncoderConfig(kind=encoder), train_tasks=tasks, steps=study.steps,
                                 batch_size=study.batch_size, lr=study.lr, seed=seed, init_from=init,
                                 train_clips=clips)


def finetune(env: str, start: str, clips: int, scale: str, seed: int = 0, workers: int = 1,
             cache: ArtifactCache | None = None, init_state: dict | None = None):
    """One run of the study (resumable, cached). The MAE start reads `init_state`, by default the released
    pretrained encoder, or below `full` scale, while none is released, the pretraining run of that scale."""
    cfg = run_config(env, start, clips, scale, seed)
    if cfg.init_from and init_state is None:
        init_state = pretrained_state(scale)
    return train_inverse_dynamics(cfg, workers=workers, cache=cache, init_state=init_state)   # read only with init_from


def pretrained_state(scale: str) -> dict:
    """The MAE weights the `vit-mae` start reads at `scale` (`TrainedModel.load_for`'s rule)."""
    return pretraining.MODEL.load_for(scale).state_dict()


def heldout(env: str, scale: str, seed: int = 0) -> OracleDataset:
    """The study's held-out trajectories: the first clips of unseen tasks (as notebook 04's)."""
    n = study_config(scale).heldout_trajectories
    return load_dataset(env, tasks_for(env, n, seed, split="unseen"), seed=seed, split="unseen").head(n)


def run_study(env: str, scale: str, seed: int = 0, workers: int = 1, progress: bool = False) -> list[dict]:
    """Every (start, size) run of the study, trained or loaded, scored on the held-out clips and by the replay
    check: one row each, with its training seconds. With `progress`, a bar counts the runs."""
    study, held, init = study_config(scale), heldout(env, scale, seed), pretrained_state(scale)
    rows = []
    runs = [(start, clips) for start in STARTS for clips in study.sizes]
    for start, clips in tqdm(runs, desc=f"pretraining study {env}", disable=not (progress and progress_enabled())):
        run = finetune(env, start, clips, scale, seed, workers, init_state=init)
        err = state_errors(run.model, held)
        rows.append({"start": start, "clips": clips, "state_mse": err["state_mse"], "action_mse": err["action_mse"],
                     "relative_state_mse": err["state_mse"] / err["mean_state_mse"],
                     "suction_accuracy": err["suction_accuracy"],
                     "replay_success": replay_success(env, run.model, study.replay_tasks, seed),
                     "train_seconds": round(run.log.seconds[-1], 1)})
    return rows


def curve(rows: list[dict], start: str, metric: str = "state_mse") -> tuple[list[int], list[float]]:
    """(sizes, `metric`) of one start's runs, by size."""
    mine = sorted((r["clips"], r[metric]) for r in rows if r["start"] == start)
    return [n for n, _ in mine], [v for _, v in mine]


def trajectories_to_match(rows: list[dict], start: str, reference: str, metric: str = "state_mse") -> dict[int, int | None]:
    """For each size of `start`, the fewest trajectories with which `reference` does as well (`metric` no higher);
    None where no size of the study's range does: the paper's "1K pretrained matches 10K from scratch"."""
    ref = list(zip(*curve(rows, reference, metric)))
    return {n: next((m for m, v in ref if v <= value), None) for n, value in zip(*curve(rows, start, metric))}


def replay_success(env: str, model, tasks: int, seed: int = 0) -> float:
    """The replay check's success for one p_psi on `tasks` unseen tasks (kitchen-tasks: subtask completion)."""
    domain = get_domain(env)
    planner = ReplayPlanner(env, model.cfg.encoder.kind, inverse_dynamics=model)
    with domain.make_env() as sim:
        return float(np.mean([run_episode(domain, sim, planner, task).success
                              for task in domain.sample_tasks("unseen", tasks, seed)]))


def main(argv=None) -> None:
    """Train (or resume) every run of the study for one domain ahead of notebook 08, and print its table."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m hip_lite.report.data_efficiency",
                                     description="run notebook 08's inverse-dynamics pretraining study for one domain")
    parser.add_argument("--env", required=True)
    parser.add_argument("--scale", default="full")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1, help="processes for dataset generation")
    args = parser.parse_args(argv)
    for r in run_study(args.env, args.scale, args.seed, args.workers, progress=True):
        print(f"{r['start']:>8} {r['clips']:6d} clips: state MSE {r['state_mse']:.5f} ({r['relative_state_mse']:.3f} of "
              f"the mean state's), action MSE {r['action_mse']:.6f}, replay {r['replay_success']:.2f}, "
              f"{r['train_seconds']:.0f} s of training")


if __name__ == "__main__":
    main()
