"""The closed loop (Algorithm 1: episodes, evaluation, diagnosis) and the planners, by name."""
from hip_lite.planners.base import Planner, SubgoalPlan
from hip_lite.planners.hip import HiPPlanner
from hip_lite.planners.oracle import OraclePlanner
from hip_lite.planners.replay import ReplayPlanner

PLANNERS = {
    "oracle": OraclePlanner,
    "replay-resnet": lambda env: ReplayPlanner(env, "resnet"),
    "replay-vit": lambda env: ReplayPlanner(env, "vit"),
    "hip": lambda env: HiPPlanner(env),
    "hip-oracle-subgoals": lambda env: HiPPlanner(env, "hip-oracle-subgoals", subgoals="oracle"),
    "hip-no-visual-refinement": lambda env: HiPPlanner(env, "hip-no-visual-refinement", omega_prime=0.0),
    "hip-no-refinement": lambda env: HiPPlanner(env, "hip-no-refinement", subgoals="random", omega_prime=0.0),
    "hip-best-of-8": lambda env: HiPPlanner(env, "hip-best-of-8", plan_candidates=8),
}


def make_planner(name: str, env: str) -> Planner:
    """The planner called `name` for domain `env`; raises ValueError listing the valid names."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    return PLANNERS[name](env)


__all__ = ["PLANNERS", "HiPPlanner", "OraclePlanner", "Planner", "ReplayPlanner", "SubgoalPlan", "make_planner"]
