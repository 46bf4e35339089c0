"""The closed loop (Algorithm 1: episodes, evaluation, diagnosis) and the planners, by name.

Each entry makes its planner for (env, scale). HiP's planners read the released weights whatever the
scale; a baseline reads its released model, or at `ci` scale, while none is released, its ci run
(`core.release.TrainedModel.load_for`).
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


def _policy(baseline: str):
    """A goal-conditioned policy of Table 1, given the oracle's subgoals (planners.policies)."""
    def make(env: str, scale: str) -> Planner:
        from hip_lite.planners.policies import OracleSubgoalPolicyPlanner   # lazy: torch and the LM

        return OracleSubgoalPolicyPlanner.of(baseline, env, scale)
    return make


def _unipi(env: str, scale: str) -> Planner:
    """UniPi (Table 1): a video plan for the goal itself, T frames at a time, no task level (planners.unipi)."""
    from hip_lite.planners.unipi import UniPiPlanner   # lazy: the video model (flushes denormals; see models.py)

    return UniPiPlanner(env, scale)


def _saycan(env: str, scale: str) -> Planner:
    """SayCan (Table 1): the LM's candidates weighed by a pick-and-place skill's affordance (planners.saycan)."""
    from hip_lite.planners.saycan import SayCanPlanner   # lazy: torch and the LM

    return SayCanPlanner(env, scale)


PLANNERS = {
    "oracle": _oracle,
    "replay-resnet": _replay("resnet"),
    "replay-vit": _replay("vit"),
    "hip": _hip(),
    "hip-oracle-subgoals": _hip(name="hip-oracle-subgoals", subgoals="oracle"),
    "hip-no-visual-refinement": _hip(name="hip-no-visual-refinement", omega_prime=0.0),
    "hip-no-refinement": _hip(name="hip-no-refinement", subgoals="random", omega_prime=0.0),
    "hip-best-of-8": _hip(name="hip-best-of-8", plan_candidates=8),
    "transformer-bc": _policy("transformer-bc"),     # Table 1's baselines (hip_lite/baselines/)
    "gato": _policy("gato"),
    "trajectory-transformer": _policy("trajectory-transformer"),
    "action-diffuser": _policy("action-diffuser"),
    "saycan": _saycan,
    "unipi": _unipi,
}


def make_planner(name: str, env: str, scale: str = "full") -> Planner:
    """The planner called `name` for domain `env`, evaluated at `scale` (which only a baseline whose model
    is not released yet reads); raises ValueError listing the valid names."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    return PLANNERS[name](env, scale)


__all__ = ["PLANNERS", "ClosedLoopPlan", "OraclePlanner", "Planner", "SubgoalPlan", "make_planner"]
