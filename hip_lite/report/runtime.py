"""Where HiP's time goes (notebook 10): the paper's runtime table from `evaluate`'s timers, each model's
size and FLOPs per call, how planning cost grows with DDIM steps and M, and what training cost.

Every number is measured on the machine that runs it (`describe_device()` says which); the paper's are
GPU seconds from its runtime appendix, printed beside ours, never mixed with them.
"""
from __future__ import annotations

import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from hip_lite.envs import get_domain
from hip_lite.report.baselines import training_budget

# (our timer's component, the paper's column), in the paper's order; each is reported per planned subgoal
COMPONENTS = (("candidate_generation", "subgoal candidate generation"),
              ("subgoal_classification", "subgoal classification"),
              ("visual_planning", "visual planning"),
              ("action_planning", "action planning"),
              ("action_execution", "action execution"))
PLANNING = ("candidate_generation", "subgoal_classification", "visual_planning", "action_planning")
# the paper's runtime appendix (seconds on its GPUs, averaged over 1,000 seen tasks): the five columns, then the episode
PAPER_SECONDS = {"paint-block": (1.85, 0.41, 7.32, 0.91, 6.35, 80.61),
                 "object-arrange": (1.90, 0.43, 7.39, 0.89, 9.57, 78.71),
                 "kitchen-tasks": (1.81, 0.41, 7.35, 0.98, 1.28, 40.37)}
# the paper's models for each level (its architecture appendix names them; sizes as their own papers give them)
PAPER_MODELS = {"language model": "GPT-3.5 through its API (size not published)",
                "subgoal classifier f_phi": "ResNet-18 (11.7 M) + Flan-T5-Base text encoder (250 M) + 4-layer MLP",
                "video autoencoder + noise model": "PVDM-L (size not stated in the paper)",
                "inverse dynamics": "ViT-B (86 M; VC-1 initialised)"}


def runtime_row(report: dict) -> dict:
    """Seconds per planned subgoal for each component of one `evaluate` report, HiP's planning time per
    subgoal (candidates + classification + visual + action planning) and the mean episode time (the sum
    of an episode's components: resets and success checks are the only time outside them)."""
    subgoals = max(report["subgoals_attempted"], 1)
    per_subgoal = {k: report["timing"].get(k, {}).get("total_s", 0.0) / subgoals for k, _ in COMPONENTS}
    episodes = [sum(c["total_s"] for c in r["timing"].values()) for r in report["results"]]
    return {"env": report["env"], "per_subgoal": per_subgoal, "planning_per_subgoal": sum(per_subgoal[k] for k in PLANNING),
            "episode": float(np.mean(episodes)) if episodes else 0.0, "episodes": len(episodes), "subgoals": subgoals,
            "subgoals_per_episode": subgoals / max(len(episodes), 1)}


def runtime_lines(rows: list[dict]) -> list[str]:
    """The paper's runtime table, ours beside its GPU seconds."""
    head = ["candidates", "classify", "visual", "action plan", "execute", "episode"]
    lines = [f"{'seconds':<26}" + "".join(f"{h:>12}" for h in head)]
    for row in rows:
        ours = [row["per_subgoal"][k] for k, _ in COMPONENTS] + [row["episode"]]
        lines.append(f"{row['env'] + ' (ours)':<26}" + "".join(f"{v:12.3f}" for v in ours))
        lines.append(f"{row['env'] + ' (paper, GPU)':<26}" + "".join(f"{v:12.2f}" for v in PAPER_SECONDS[row["env"]]))
    return lines


def episode_lengths(report: dict) -> list[tuple[int, float]]:
    """(subgoals planned, seconds) per episode of an `evaluate` report: how episode time grows with length."""
    return [(len(r["subgoals"]), sum(c["total_s"] for c in r["timing"].values())) for r in report["results"]]


class _GlobalOnly:
    """A stand-in for FlopCounterMode's module tracker, which counts per module by hooking the backward
    pass, and those hooks break the guidance gradient (torch.autograd.grad) inside a video plan."""
    parents = {"Global"}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def count_flops(call) -> tuple[float, object]:
    """(FLOPs, result) of `call()`, as torch's FlopCounterMode counts them (matrix products and convolutions,
    forward and backward: what dominates; elementwise work is left out)."""
    counter = FlopCounterMode(display=False)
    counter.mod_tracker = _GlobalOnly()
    with counter:
        out = call()
    return float(counter.get_total_flops()), out


def parameters(*modules) -> int:
    """Parameters of the given modules together (None counts nothing)."""
    return sum(p.numel() for m in modules if m is not None for p in m.parameters())


def model_sizes(env: str, seed: int = 0) -> list[dict]:
    """Each level's released models for `env`: parameters and FLOPs of one call, as HiP makes it in the loop
    (one proposal of M candidates, one f_phi choice, one guided video plan, one video's actions)."""
    from hip_lite.action.inverse_dynamics import load_released as load_inverse_dynamics   # lazy: the models
    from hip_lite.task import language, subgoal_classifier
    from hip_lite.task.proposer import LMProposer
    from hip_lite.visual.video_planner import VideoPlanner

    domain = get_domain(env)
    task = domain.sample_tasks("unseen", 1, seed)[0]
    goal = domain.goal_text(task)
    with domain.make_env() as sim:
        obs = sim.reset(task)
    lm = language.load_released()
    f_phi = subgoal_classifier.load_released(env, lm)
    video = VideoPlanner.released(env, lm)
    inverse = load_inverse_dynamics(env, "resnet")
    proposer, text = LMProposer(lm, env), subgoal_classifier.TextFeatures.of(f_phi, lm)
    flops_lm, candidates = count_flops(lambda: proposer.propose(goal, domain.num_candidates, np.random.default_rng(seed)))
    subgoal_classifier.choose(f_phi, text, obs, goal, candidates)   # the LM features of goal and candidates, cached
    flops_f, _ = count_flops(lambda: subgoal_classifier.choose(f_phi, text, obs, goal, candidates))
    flops_v, plan = count_flops(lambda: video.plan(obs[None], [candidates[0]], seed=seed)[0])
    flops_a, _ = count_flops(lambda: inverse.predict_actions(plan))
    return [
        {"level": "language model", "ours": "decoder-only transformer (ours, trained on the goal language)",
         "params": parameters(lm), "flops_per_call": flops_lm, "call": f"propose M = {domain.num_candidates}"},
        {"level": "subgoal classifier f_phi", "ours": type(f_phi).__name__, "params": parameters(f_phi),
         "flops_per_call": flops_f, "call": "choose among M (LM features cached)"},
        {"level": "video autoencoder + noise model", "ours": "tri-plane autoencoder + latent denoiser (+ g_psi, refit head)",
         "params": parameters(video.autoencoder, video.model, video.classifier, video.pick_place_head),
         "flops_per_call": flops_v, "call": f"one guided plan, {video.steps} DDIM steps"},
        {"level": "inverse dynamics", "ours": "small ResNet", "params": parameters(inverse),
         "flops_per_call": flops_a, "call": "actions of one video"},
    ]


def ddim_sweep(env: str, steps: tuple[int, ...], n_tasks: int, seed: int = 0) -> list[dict]:
    """Visual planning's speed against its quality: seconds per plan (one plan at a time, as in the loop) and
    plan success (p_psi's actions executed from the case's start) for each DDIM step count, on the subgoals
    of `n_tasks` unseen tasks."""
    from hip_lite.action.inverse_dynamics import load_released as load_inverse_dynamics   # lazy: the models
    from hip_lite.task import language
    from hip_lite.visual.plan_evaluation import follow_plans, plan_cases, unseen_subgoal_cases
    from hip_lite.visual.video_planner import VideoPlanner

    video, inverse = VideoPlanner.released(env, language.load_released()), load_inverse_dynamics(env, "resnet")
    cases = unseen_subgoal_cases(env, n_tasks, seed)
    rows = []
    for k in steps:
        plans, seconds = plan_cases(video, cases, batch=1, seed=seed, steps=k)
        outcomes = follow_plans(env, cases, plans, inverse)
        rows.append({"steps": k, "seconds_per_plan": seconds, "plan_success": float(np.mean(outcomes == "done")),
                     "cases": len(cases)})
    return rows


def candidates_sweep(env: str, Ms: tuple[int, ...], rows: int, seed: int = 0) -> list[dict]:
    """Seconds per subgoal of candidate generation and of f_phi's choice for each M, on the first `rows`
    held-out D_classify rows (their goal and first frame)."""
    from hip_lite.envs.datasets import load_dataset   # lazy: the models
    from hip_lite.task import language, subgoal_classifier
    from hip_lite.task.proposer import LMProposer

    lm = language.load_released()
    f_phi = subgoal_classifier.load_released(env, lm)
    text, proposer = subgoal_classifier.TextFeatures.of(f_phi, lm), LMProposer(lm, env)
    data = load_dataset(env, max(2, rows // 3), seed=seed, split="unseen").head(rows)
    out = []
    for M in Ms:
        gen = choose = 0.0
        for i, goal in enumerate(data.goals):
            start = time.perf_counter()
            candidates = proposer.propose(goal, M, np.random.default_rng([seed, i]))
            middle = time.perf_counter()
            subgoal_classifier.choose(f_phi, text, data.frames[i, 0], goal, candidates)
            gen, choose = gen + middle - start, choose + time.perf_counter() - middle
        out.append({"M": M, "candidate_generation": gen / len(data), "subgoal_classification": choose / len(data),
                    "rows": len(data)})
    return out


def training_minutes(names: list[str]) -> dict[str, float | None]:
    """Wall minutes of training recorded with each released model (None: not released), as notebook 06's
    budget table reads them (`report.baselines.training_budget`)."""
    return {name: (training_budget(name) or {}).get("training_minutes") for name in names}


def runtime_figure(rows: list[dict]):
    """Seconds per subgoal of each component, ours beside the paper's GPU seconds, one panel per domain (log scale)."""
    import matplotlib.pyplot as plt   # lazy: the measurements above need no plotting

    fig, axes = plt.subplots(1, len(rows), figsize=(4.2 * len(rows), 3.2), squeeze=False, sharey=True)
    x = np.arange(len(COMPONENTS))
    for ax, row in zip(axes[0], rows):
        ax.bar(x - 0.2, [row["per_subgoal"][k] for k, _ in COMPONENTS], 0.4, label="ours (2 CPU cores)")
        ax.bar(x + 0.2, PAPER_SECONDS[row["env"]][:len(COMPONENTS)], 0.4, label="paper (GPU)")
        ax.set(yscale="log", title=row["env"], xticks=x)
        ax.set_xticklabels([label.replace(" ", "\n", 1) for _, label in COMPONENTS], fontsize=7)
    axes[0, 0].set_ylabel("seconds per subgoal")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def ddim_figure(sweep: list[dict], env: str):
    """Seconds per plan and plan success against DDIM steps: the speed-quality trade-off."""
    import matplotlib.pyplot as plt   # lazy

    fig, ax = plt.subplots(figsize=(4.5, 3))
    steps = [r["steps"] for r in sweep]
    ax.plot(steps, [r["seconds_per_plan"] for r in sweep], "o-", color="C0")
    ax.set(xlabel="DDIM steps", ylabel="seconds per plan", title=f"visual planning, {env}")
    twin = ax.twinx()
    twin.plot(steps, [r["plan_success"] for r in sweep], "s--", color="C1")
    twin.set(ylabel="plan success", ylim=(0, 1.02))
    ax.yaxis.label.set_color("C0"), twin.yaxis.label.set_color("C1")
    fig.tight_layout()
    return fig
