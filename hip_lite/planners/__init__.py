"""Planners by name. The oracle comes first; learned planners join as their models land."""
from hip_lite.planners.base import Planner, SubgoalPlan
from hip_lite.planners.oracle import OraclePlanner
from hip_lite.planners.replay import ReplayPlanner

PLANNERS = {
    "oracle": OraclePlanner,
    "replay-resnet": lambda env: ReplayPlanner(env, "resnet"),
    "replay-vit": lambda env: ReplayPlanner(env, "vit"),
}


def make_planner(name: str, env: str) -> Planner:
    """The planner called `name` for domain `env`; raises ValueError listing the valid names."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    return PLANNERS[name](env)


__all__ = ["PLANNERS", "OraclePlanner", "Planner", "ReplayPlanner", "SubgoalPlan", "make_planner"]
