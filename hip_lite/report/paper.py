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
# The inverse-dynamics pretraining figure (no numbers but these): labelled trajectories with which each start
# reaches the same action error, per domain: VC-1-initialised ViT-B, scratch ViT-B, scratch ResNet-18
PAPER_TRAJECTORIES_TO_MATCH = {
    env: {"vit-mae": pretrained, "vit": 10_000, "resnet": resnet}
    for env, (pretrained, resnet) in {"paint-block": (1000, 2500), "object-arrange": (1000, 2500),
                                      "kitchen-tasks": (3500, 6000)}.items()}

# The video pretraining figure, in words (it prints no numbers): Ego4D pretraining, in-domain data 100 / 75 / 50 %
PAPER_VIDEO_PRETRAINING = ("pretrained on Ego4D, the video model gives HiP a higher success rate and a lower FVD at "
                           "100, 75 and 50 % of the in-domain videos, and the gap widens as the data shrinks")


# Table 1's baseline rows, by planner, domain and split (HiP's rows sit in each domain's settings). The four
# behaviour-cloning baselines are given oracle subgoals, as in the paper; SayCan is not run on kitchen-tasks.
_SPLITS = ("seen", "unseen")
PAPER_BASELINES: dict[str, dict[str, dict[str, PaperNumber]]] = {
    planner: {env: dict(zip(_SPLITS, pair)) for env, pair in rows.items()} for planner, rows in {
        "transformer-bc": {"paint-block": ((8.3, 1.9), (5.1, 1.6)), "object-arrange": ((10.2, 2.9), (7.3, 1.7)),
                           "kitchen-tasks": ((48.4, 21.6), (32.1, 24.2))},
        "gato": {"paint-block": ((31.2, 2.4), (28.6, 2.9)), "object-arrange": ((37.9, 3.3), (36.5, 3.2)),
                 "kitchen-tasks": ((70.2, 10.8), (66.8, 12.2))},
        "trajectory-transformer": {"paint-block": ((22.1, 2.1), (22.3, 2.5)), "object-arrange": ((30.5, 2.3), (29.8, 2.9)),
                                   "kitchen-tasks": ((66.4, 20.7), (52.1, 22.3))},
        "action-diffuser": {"paint-block": ((21.6, 2.6), (18.2, 2.3)), "object-arrange": ((29.2, 2.4), (27.6, 2.1)),
                            "kitchen-tasks": ((65.9, 23.2), (55.1, 22.8))},
        "unipi": {"paint-block": ((37.2, 3.8), (35.3, 3.2)), "object-arrange": ((44.1, 3.1), (44.2, 2.9)),
                  "kitchen-tasks": ((74.6, 14.8), (73.4, 11.2))},
        "saycan": {"paint-block": ((67.2, 3.3), (62.8, 3.7)), "object-arrange": ((70.3, 2.6), (66.9, 2.8))},
    }.items()}


def paper_success(planner: str, env: str, split: str) -> PaperNumber | None:
    """(mean, standard error) in % that the paper reports for `planner` (Table 1), or None if it reports none."""
    if planner in PAPER_BASELINES:
        return PAPER_BASELINES[planner].get(env, {}).get(split)
    return domain_settings(env).paper_success.get((planner, split))


def paper_refinement(env: str) -> dict[str, PaperNumber]:
    """The paper's refinement ablation on `env`'s unseen tasks (appendix E.3), by planner; empty where it has none."""
    return domain_settings(env).paper_refinement
