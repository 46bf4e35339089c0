"""Scale presets: `ci` (minutes on a laptop, used by the tests) and `full` (the committed results).

Each later model adds its own config dataclass with `ci` and `full` presets beside these; this
file holds the knobs shared by every notebook.
"""
from dataclasses import dataclass

# T, frames (and robot states) per subgoal. The paper uses 50; the video model's latent and its
# training time grow linearly in T (measured in notebook 00), and 16 steps still give the oracle
# smooth pick-and-place motions with >= 2 frames per approach/lift segment, so 16 it is.
FRAMES_PER_SUBGOAL = 16


@dataclass(frozen=True)
class Scale:
    name: str
    train_tasks: int          # train-split tasks whose oracle executions fill the datasets
    eval_tasks: int           # tasks per split per seed in closed-loop evaluation
    eval_seeds: tuple[int, ...]
    dataset_workers: int = 1  # processes used to generate datasets


SCALES = {
    "ci": Scale(name="ci", train_tasks=16, eval_tasks=4, eval_seeds=(0,)),
    "full": Scale(name="full", train_tasks=1000, eval_tasks=50, eval_seeds=(0, 1, 2), dataset_workers=2),
}


def get_scale(name: str | Scale) -> Scale:
    """Look up a preset by name; raises ValueError listing the valid names."""
    if isinstance(name, Scale):
        return name
    if name not in SCALES:
        raise ValueError(f"unknown scale {name!r}; valid scales: {', '.join(SCALES)}")
    return SCALES[name]
