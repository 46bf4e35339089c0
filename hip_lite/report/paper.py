"""The paper's numbers that the notebooks show beside ours (transcribed from the HiP paper, NeurIPS 2023).

Each domain's results sit in its settings (`envs.SETTINGS`: Table 1, the refinement ablation); here are
the lookups, and what belongs to no one domain. Success rates in %, (mean, standard error) over the
paper's 4 seeds and 1000 tasks per split; kitchen-tasks reports subtask completion.
"""
from __future__ import annotations

from hip_lite.envs import domain_settings
from hip_lite.envs.settings import PaperNumber

PAPER_SECONDS_PER_SUBGOAL = 7.32   # sampling one video plan, on the paper's GPU (its runtime table)
# How often a chooser picks the right one of M = 6 LM candidates on paint-block (appendix E.1), in %
PAPER_SUBGOAL_CHOICE = {"f_phi": (98.2, 1.5), "diffusion ELBO": (54.3, 7.2)}


def paper_success(planner: str, env: str, split: str) -> PaperNumber | None:
    """(mean, standard error) in % that the paper reports for `planner` (Table 1), or None if it reports none."""
    return domain_settings(env).paper_success.get((planner, split))


def paper_refinement(env: str) -> dict[str, PaperNumber]:
    """The paper's refinement ablation on `env`'s unseen tasks (appendix E.3), by planner; empty where it has none."""
    return domain_settings(env).paper_refinement
