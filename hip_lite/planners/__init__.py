"""The closed loop (Algorithm 1: episodes, evaluation, diagnosis) and the planners, by name.

Each entry makes its planner for (env, scale): the scale an evaluation runs at, which a planner whose model
is not released yet may read; HiP's planners read the released weights whatever the scale.
"""
from hip_lite.planners.base import ClosedLoopPlan, Planner, SubgoalPlan
from hip_lite.planners.oracle import OraclePlanner


def _oracle(env: str, scale: str) -> Planner:
    return OraclePlanner(env)


def _replay(encoder: str):
    def make(env: str, scale: str) -> Planner:
        from hip_lite.planners.replay import ReplayPlanner   # lazy: torch, only for the learned planners

        return ReplayPlanner(env, encoder)
    return make


def _hip(**options):
    def make(env: str, scale: str) -> Planner:
        from hip_lite.planners.hip import HiPPlanner   # lazy: the video model (flushes denormals; see models.py)

        return HiPPlanner(env, **options)
    return make


PLANNERS = {
    "oracle": _oracle,
    "replay-resnet": _replay("resnet"),
    "replay-vit": _replay("vit"),
    "hip": _hip(),
    "hip-oracle-subgoals": _hip(name="hip-oracle-subgoals", subgoals="oracle"),
    "hip-no-visual-refinement": _hip(name="hip-no-visual-refinement", omega_prime=0.0),
    "hip-no-refinement": _hip(name="hip-no-refinement", subgoals="random", omega_prime=0.0),
    "hip-best-of-8": _hip(name="hip-best-of-8", plan_candidates=8),
}


def make_planner(name: str, env: str, scale: str = "full") -> Planner:
    """The planner called `name` for domain `env`, evaluated at `scale`; raises ValueError listing the valid names."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    return PLANNERS[name](env, scale)


__all__ = ["PLANNERS", "ClosedLoopPlan", "OraclePlanner", "Planner", "SubgoalPlan", "make_planner"]
