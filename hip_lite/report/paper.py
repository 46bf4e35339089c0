"""The paper's numbers that the notebooks show beside ours (transcribed from the HiP paper, NeurIPS 2023).

Success rates in %, (mean, standard error) over the paper's 4 seeds and 1000 tasks per split.
Kitchen-tasks reports subtask completion. Only what a notebook compares against is kept here.
"""
from __future__ import annotations

PAPER_SECONDS_PER_SUBGOAL = 7.32   # sampling one video plan, on the paper's GPU (its runtime table)

# Table 1: long-horizon task success, by planner, domain and split
HIP_SUCCESS = {
    "hip": {
        ("paint-block", "seen"): (74.3, 1.9), ("paint-block", "unseen"): (72.8, 1.7),
        ("object-arrange", "seen"): (75.0, 2.8), ("object-arrange", "unseen"): (75.4, 2.6),
        ("kitchen-tasks", "seen"): (85.8, 9.4), ("kitchen-tasks", "unseen"): (83.5, 10.2),
    },
    "hip-oracle-subgoals": {
        ("paint-block", "seen"): (81.2, 1.8), ("paint-block", "unseen"): (79.6, 1.9),
        ("object-arrange", "seen"): (91.8, 2.9), ("object-arrange", "unseen"): (92.3, 2.3),
        ("kitchen-tasks", "seen"): (92.8, 7.1), ("kitchen-tasks", "unseen"): (89.8, 7.6),
    },
}

# Appendix: visual-plan refinement on paint-block, unseen tasks
VISUAL_REFINEMENT_PAINT_BLOCK_UNSEEN = {
    "hip": (72.8, 1.7),                        # g_psi gradient guidance
    "hip-no-visual-refinement": (71.1, 1.3),
}


def paper_success(planner: str, env: str, split: str) -> tuple[float, float] | None:
    """(mean, standard error) in % that the paper reports for `planner`, or None if it reports none."""
    return HIP_SUCCESS.get(planner, {}).get((env, split))
