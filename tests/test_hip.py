"""HiP end to end with the released paint-block models: the planners run and time every component."""
import pytest

from hip_lite.evaluation import evaluate
from hip_lite.planners import HiPPlanner


def test_unknown_subgoal_source_is_refused():
    with pytest.raises(ValueError, match="valid: learned, random, oracle"):
        HiPPlanner("paint-block", subgoals="psychic")


@pytest.mark.parametrize("planner,components", [
    ("hip", {"candidate_generation", "subgoal_classification", "visual_planning", "action_planning",
             "action_execution"}),
    ("hip-oracle-subgoals", {"visual_planning", "action_planning", "action_execution"}),
])
def test_hip_planners_run_one_episode(planner, components):
    report = evaluate("paint-block", planner, "unseen", tasks=1, scale="ci")
    assert report["planner"] == planner and 0.0 <= report["success_rate"] <= 1.0
    assert components <= set(report["timing"])
    assert report["results"][0]["subgoals"], "the planner proposed no subgoal"
