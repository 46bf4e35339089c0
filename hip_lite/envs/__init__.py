"""The simulator side: robot, camera, domains, oracle, and the datasets cut from its executions; domains by name."""
from hip_lite.envs.base import SPLITS, Domain, TabletopEnv, check_split
from hip_lite.envs.kitchen_tasks import KitchenTasks
from hip_lite.envs.object_arrange import ObjectArrange
from hip_lite.envs.paint_block import PaintBlock
from hip_lite.envs.settings import DomainSettings

# One entry per domain: its Domain (envs/<domain>.py) and its settings. The LM reads every domain's
# goals (`task.language.corpus`), so a new domain retrains the LM, and then f_phi and the video models,
# whose identities hold the LM's fingerprint.
_REGISTRY = [
    (PaintBlock(), DomainSettings(
        # plan success was still climbing at 32,000 steps (0.30, 0.39, 0.43 at 28k, 30k, 32k: notebook 03's
        # curve), so it trains on; its first 12,000 steps were without grounding, the rest grounded (`grow`)
        diffusion={"steps": 48000},
        refit_tasks=3000,
        paper_success={("hip", "seen"): (74.3, 1.9), ("hip", "unseen"): (72.8, 1.7),
                       ("hip-oracle-subgoals", "seen"): (81.2, 1.8), ("hip-oracle-subgoals", "unseen"): (79.6, 1.9)},
        paper_refinement={"hip": (72.8, 1.7),                         # g_psi gradient guidance
                          "hip-no-visual-refinement": (71.1, 1.3)})),
    (ObjectArrange(), DomainSettings(
        # the pooled-feature MLP never learned it (it stayed at the image-blind rule's accuracy, see
        # `goal_order_accuracy`), so f_phi is the decoder on pretrained image tokens, with mirrored images
        # and more steps
        classifier={"readout": "decoder", "mirror": True, "steps": 6000},
        refit_tasks=3000,
        paper_success={("hip", "seen"): (75.0, 2.8), ("hip", "unseen"): (75.4, 2.6),
                       ("hip-oracle-subgoals", "seen"): (91.8, 2.9), ("hip-oracle-subgoals", "unseen"): (92.3, 2.3)})),
    (KitchenTasks(), DomainSettings(
        # the tiled floor differs from any one colour: what moves weighs 5x in the autoencoder's loss
        autoencoder={"foreground": "motion"},
        paper_success={("hip", "seen"): (85.8, 9.4), ("hip", "unseen"): (83.5, 10.2),
                       ("hip-oracle-subgoals", "seen"): (92.8, 7.1), ("hip-oracle-subgoals", "unseen"): (89.8, 7.6)})),
]
DOMAINS: dict[str, Domain] = {d.name: d for d, _ in _REGISTRY}
SETTINGS: dict[str, DomainSettings] = {d.name: s for d, s in _REGISTRY}


def get_domain(name: str) -> Domain:
    """The domain called `name`; raises ValueError listing the valid names."""
    if name not in DOMAINS:
        raise ValueError(f"unknown env {name!r}; valid envs: {', '.join(DOMAINS)}")
    return DOMAINS[name]


def domain_settings(name: str) -> DomainSettings:
    """The settings of the domain called `name`; raises ValueError listing the valid names."""
    get_domain(name)
    return SETTINGS[name]


# More seen tasks than the video model's (seed 0): the pick / place head is refit on them at full scale
# (`visual.grounding_refit`), and the calibrated scene's f_phi reads the same dataset.
EXTRA_SEED = 1
OTHER_REFIT_TASKS = 3000   # how many, for a domain whose planner keeps the video model's own head


def extra_seen_tasks(name: str) -> int:
    """How many seen tasks of seed `EXTRA_SEED` the domain's full-scale refit reads."""
    return domain_settings(name).refit_tasks or OTHER_REFIT_TASKS


__all__ = ["DOMAINS", "EXTRA_SEED", "SETTINGS", "SPLITS", "Domain", "DomainSettings", "TabletopEnv", "check_split",
           "domain_settings", "extra_seen_tasks", "get_domain"]
