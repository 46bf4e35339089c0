"""What the models and notebooks set per domain, beside its envs/ module: one `DomainSettings` entry each
(`envs.SETTINGS`), so that a new domain is its module plus one entry.

The domain's own module keeps what belongs to the task family (M, the subgoal budget, the goal
language); this record holds what training and evaluation choose for it (each model's full-scale config
where it differs from that model's defaults) and the paper's numbers it is compared with.
"""
from __future__ import annotations

from dataclasses import dataclass, field

PaperNumber = tuple[float, float]   # (mean, standard error) in %, over the paper's 4 seeds and 1000 tasks per split


@dataclass(frozen=True)
class DomainSettings:
    classifier: dict = field(default_factory=dict)    # f_phi's full-scale config (`ClassifierConfig` fields)
    autoencoder: dict = field(default_factory=dict)   # the video autoencoder's (`AutoencoderConfig`)
    diffusion: dict = field(default_factory=dict)     # the video model's (`DiffusionConfig`; `steps` is a budget)
    refit_tasks: int | None = None    # extra seen tasks the pick / place head is refit on; None: the planner
                                      # keeps the video model's own head (`grounding_refit`)
    # the paper's results (kitchen-tasks: subtask completion): Table 1 by (planner, split), and the
    # appendix E.3 refinement ablation on unseen tasks, by planner, where it reports one
    paper_success: dict[tuple[str, str], PaperNumber] = field(default_factory=dict)
    paper_refinement: dict[str, PaperNumber] = field(default_factory=dict)
