"""HiP end to end with the released paint-block models: the planners run and time every component."""
import numpy as np
import pytest

from hip_lite.core.timing import Timer
from hip_lite.envs import get_domain
from hip_lite.planners import make_planner
from hip_lite.planners.evaluation import evaluate
from hip_lite.planners.hip import HiPPlanner
from hip_lite.visual.video_planner import BestOfK

pytestmark = pytest.mark.slow      # every test here loads the released models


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
    episode = report["results"][0]
    assert report["planner"] == planner and report["success_rate"] == episode["success"]
    assert components <= set(report["timing"])
    assert episode["subgoals"], "the planner proposed no subgoal"
    # one video plan and one action plan per subgoal it chose, one completion verdict each
    assert report["timing"]["visual_planning"]["calls"] == report["timing"]["action_planning"]["calls"] \
        == len(episode["subgoals"]) == len(episode["completed"]) == report["subgoals_attempted"]


def test_best_of_8_plans_one_subgoal_from_eight_samples():
    planner = make_planner("hip-best-of-8", "paint-block")
    assert isinstance(planner.video, BestOfK) and planner.video.candidates == 8
    domain = get_domain("paint-block")
    task = domain.sample_tasks("unseen", 1, 0)[0]
    with domain.make_env() as env:
        obs = env.reset(task)
        planner.reset(env, task, domain.goal_text(task))
        plan = planner.plan(obs, Timer())
    assert plan.video.shape[0] == len(plan.actions) + 1 and np.array_equal(plan.video[0], obs)
