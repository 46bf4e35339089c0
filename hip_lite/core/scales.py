"""Scale presets: `ci` (minutes on a laptop, used by the tests) and `full` (the committed results).

Each model has its own config dataclass with `ci` and `full` presets beside it; this file holds the
knobs shared by every notebook, and how much each notebook evaluates (`NotebookSizes`).
"""
from dataclasses import dataclass, field

# T, frames (and robot states) per subgoal. The paper uses 50; the video model's latent and its
# training time grow linearly in T (measured in notebook 00), and 16 steps still give the oracle
# smooth pick-and-place motions with >= 2 frames per approach/lift segment, so 16 it is.
FRAMES_PER_SUBGOAL = 16


@dataclass(frozen=True)
class NotebookSizes:
    """What each notebook evaluates at a scale, by notebook: a notebook asks its scale, never tests its name."""
    tolerance_tasks: int         # 00: unseen tasks of the live pixel-tolerance check
    mc_samples: int              # 01: Monte Carlo plans per goal and M
    heldout_tasks: int           # 02: unseen tasks per domain for the held-out D_classify
    coverage_rows: int           # 02: held-out rows per domain of the proposer's decoding comparison
    sweep_tasks: tuple[int, ...]  # 02: the smaller training sets of f_phi's accuracy-vs-data curve (then train_tasks)
    elbo_rows: int               # 02: held-out rows the ELBO comparator chooses on, given the true trajectory
    elbo_generated_rows: int     # 02: held-out rows it chooses on by generated videos (M plans per row)
    plan_tasks: int              # 03: unseen tasks whose every subgoal is a test case
    sweep_cases: int             # 03: cases per guidance setting
    trained_encoders: tuple[str, ...]   # 04: the inverse dynamics' encoders trained in the notebook
    replay_tasks: int            # 04: unseen tasks per seed of the replay check (walked-through domain)
    domain_replay_tasks: int     # 04: the same for each other domain
    splits: tuple[str, ...]      # 05: the splits HiP is evaluated on
    ablations: tuple[str, ...]   # 05: the refinement ablations (where the paper reports them)
    one_seed: bool               # 05: the notebook's seed alone, rather than the preset's eval_seeds
    diagnosis_tasks: int         # 05: unseen tasks of the failure analysis (their episodes run again, diagnosed)
    other_domains: bool          # 05: the other domains too (at full scale each domain has its own run)
    runtime_tasks: int           # 10: unseen HiP episodes per domain behind the runtime table
    ddim_steps: tuple[int, ...]  # 10: DDIM step counts of the speed-quality sweep
    runtime_plan_tasks: int      # 10: unseen tasks whose subgoals the DDIM sweep plans


@dataclass(frozen=True)
class Scale:
    name: str
    train_tasks: int          # train-split tasks whose oracle executions fill the datasets
    eval_tasks: int           # tasks per split per seed in closed-loop evaluation
    eval_seeds: tuple[int, ...]
    sizes: NotebookSizes = field(repr=False)   # repr=False: notebook 00 prints the shared knobs above
    dataset_workers: int = 1  # processes used to generate datasets


SCALES = {
    "ci": Scale(name="ci", train_tasks=16, eval_tasks=4, eval_seeds=(0,), sizes=NotebookSizes(
        tolerance_tasks=2, mc_samples=2_000, heldout_tasks=15, coverage_rows=20, sweep_tasks=(8,), elbo_rows=16,
        elbo_generated_rows=4, plan_tasks=6, sweep_cases=4,
        trained_encoders=("resnet",), replay_tasks=4, domain_replay_tasks=1, splits=("unseen",), ablations=(),
        one_seed=True, diagnosis_tasks=2, other_domains=True, runtime_tasks=1, ddim_steps=(5, 25),
        runtime_plan_tasks=1)),
    "full": Scale(name="full", train_tasks=1000, eval_tasks=50, eval_seeds=(0, 1, 2), dataset_workers=2, sizes=NotebookSizes(
        tolerance_tasks=20, mc_samples=20_000, heldout_tasks=300, coverage_rows=40, sweep_tasks=(125, 350), elbo_rows=400,
        elbo_generated_rows=100, plan_tasks=50, sweep_cases=100,
        trained_encoders=("resnet", "vit"), replay_tasks=50, domain_replay_tasks=50, splits=("seen", "unseen"),
        ablations=("hip-no-visual-refinement", "hip-no-refinement"), one_seed=False, diagnosis_tasks=50,
        other_domains=False,
        runtime_tasks=20, ddim_steps=(5, 10, 25, 50), runtime_plan_tasks=20)),
}


def get_scale(name: str | Scale) -> Scale:
    """Look up a preset by name; raises ValueError listing the valid names."""
    if isinstance(name, Scale):
        return name
    if name not in SCALES:
        raise ValueError(f"unknown scale {name!r}; valid scales: {', '.join(SCALES)}")
    return SCALES[name]
