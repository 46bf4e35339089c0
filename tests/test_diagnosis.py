"""Failure diagnosis: each cause is found when it is the one planted."""
import numpy as np

from hip_lite.core.scales import FRAMES_PER_SUBGOAL as T
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners import OraclePlanner, SubgoalPlan
from hip_lite.planners.diagnosis import DiagnosedPlanner, failure_cause, retry_probe
from hip_lite.planners.episodes import run_episode


class StandStill(OraclePlanner):
    """Names a subgoal (the oracle's, or a wrong one) but does not move."""

    def __init__(self, wrong: bool = False):
        super().__init__()
        self.name, self.wrong = "stand-still", wrong

    def plan(self, obs, timer):
        subgoal = self.env.next_subgoal()
        if self.wrong:
            subgoal = [w for w in self.env.domain.plan_of(self.task) if w != subgoal][-1]
        return SubgoalPlan(subgoal, np.zeros((T - 1, 7)))


class DoesFirst(StandStill):
    """Carries out `first` (any subgoal the oracle's IK can do), then names the oracle's subgoals, standing still."""

    def __init__(self, first: str):
        super().__init__()
        self.name, self.first = "does-first", first

    def plan(self, obs, timer):
        if self.first is None:
            return super().plan(obs, timer)
        subgoal, self.first = self.first, None
        return SubgoalPlan(subgoal, actions_from_states(oracle_states(self.env, subgoal, T)))


class FakeInverseDynamics:
    """Ignores the video: zeros (bad actions), or the oracle's actions from the env's current state."""

    def __init__(self, env=None):
        self.env = env

    def predict_actions(self, video):
        if self.env is None:
            return np.zeros((len(video) - 1, 7))
        return actions_from_states(oracle_states(self.env, self.env.next_subgoal(), len(video)))


def _episode(domain, env, planner):
    task = domain.sample_tasks("unseen", 1, 0)[0]
    diagnosed = DiagnosedPlanner(planner)
    result = run_episode(domain, env, diagnosed, task)
    return result, diagnosed.finish()


def test_the_oracle_has_nothing_to_diagnose(paint_block):
    with paint_block.make_env() as env:
        result, steps = _episode(paint_block, env, OraclePlanner())
    assert result.success == 1.0 and all(s.completed and s.plan.subgoal == s.oracle_subgoal for s in steps)
    assert result.progress == 1.0


def test_a_plan_that_does_not_move_completes_no_subgoal(paint_block):
    with paint_block.make_env() as env:
        result, _ = _episode(paint_block, env, StandStill())
    assert result.subgoals and not any(result.completed)   # the premise of notebook 05's ci floor
    assert result.progress == 0.0


def test_each_planted_cause_is_found(paint_block):
    with paint_block.make_env() as env:
        _, steps = _episode(paint_block, env, StandStill(wrong=True))
        assert failure_cause(env, steps, FakeInverseDynamics(), T) == ("wrong subgoal", 0)
        _, steps = _episode(paint_block, env, StandStill())
        assert failure_cause(env, steps, FakeInverseDynamics(), T) == ("bad actions", 0)
        _, steps = _episode(paint_block, env, StandStill())   # a snapshot can be restored once: run again
        final = env.state()
        assert failure_cause(env, steps, FakeInverseDynamics(env), T) == ("bad video", 0)
        assert np.allclose(env.state(), final)   # the diagnosis leaves the final state as it was


class NamesAHeldSubgoal(OraclePlanner):
    """Names a subgoal whose effect already holds (painting a colour that is there), then the oracle's next."""

    def __init__(self):
        super().__init__()
        self.name, self.calls = "names-a-held-subgoal", 0

    def plan(self, obs, timer):
        self.calls += 1
        if self.calls == 1:
            held = [f"place white block in {c} bowl" for c, need in zip(self.task.colors, self.task.needs_paint) if not need]
            return SubgoalPlan(held[0], np.zeros((T - 1, 7)))
        return super().plan(obs, timer)


def test_steps_and_episodes_count_a_completed_subgoal_the_same_way(paint_block):
    """A step whose subgoal already held before its plan ran is not completed, in the steps as in the episode."""
    task = next(t for t in paint_block.sample_tasks("unseen", 20, 0) if not all(t.needs_paint))
    diagnosed = DiagnosedPlanner(NamesAHeldSubgoal())
    with paint_block.make_env() as env:
        result = run_episode(paint_block, env, diagnosed, task)
        steps = diagnosed.finish()
    assert steps[0].held_before and not steps[0].completed and not result.completed[0]
    assert [s.completed for s in steps] == result.completed and all(result.completed[1:])


class DropsThenReplays(OraclePlanner):
    """First call: the oracle's actions for the scene with the suction let go halfway through the carry (the
    block falls on the way, and the scene changes); second call: the same actions intact, which complete the
    subgoal only in the scene they were planned for; then the oracle."""

    def __init__(self):
        super().__init__()
        self.name, self.calls = "drops-then-replays", 0

    def plan(self, obs, timer):
        self.calls += 1
        if self.calls == 2:
            return self.planned
        plan = super().plan(obs, timer)
        if self.calls == 1:
            self.planned, dropped = plan, plan.actions.copy()
            held = np.flatnonzero(dropped[:, -1] > 0.5)
            dropped[(held[0] + held[-1]) // 2:, -1] = 0.0
            plan = SubgoalPlan(plan.subgoal, dropped)
        return plan


def test_the_retry_probe_tells_a_scene_that_fails_every_plan_from_a_scene_a_failure_left(paint_block):
    task = paint_block.sample_tasks("unseen", 1, 0)
    stuck = retry_probe(paint_block, StandStill(), task)
    n = stuck["failed plans"]
    assert n == paint_block.max_subgoals                          # every plan of the episode failed
    assert stuck["planned again from the scene before"] == (0, n)
    assert stuck["the oracle from the scene after"] == (n, n)    # standing still leaves a scene the oracle can do
    assert stuck["the episodes' plans after a failed plan"] == (0, n - 1)
    # the probe takes the second call: it replays the first plan, intact, in the scene before the drop
    dropped = retry_probe(paint_block, DropsThenReplays(), task)
    assert dropped["failed plans"] == 1 and dropped["planned again from the scene before"] == (1, 1)
    assert dropped["the episodes' plans after a failed plan"] == (1, 1)     # the oracle, from where the block fell


def test_a_judged_episode_tells_valid_next_steps_from_the_others(paint_block):
    from hip_lite.planners.evaluation import choice_kinds, dead_ends
    with paint_block.make_env() as env:
        task = paint_block.sample_tasks("unseen", 1, 0)[0]
        oracle = run_episode(paint_block, env, OraclePlanner(), task, judge=True)
        still = run_episode(paint_block, env, StandStill(), task, judge=True)
        wrong = run_episode(paint_block, env, StandStill(wrong=True), task, judge=True)
        plain = run_episode(paint_block, env, OraclePlanner(), task)
    assert oracle.valid == [True] * len(oracle.subgoals) and all(oracle.completed)
    assert still.valid == [True] * len(still.subgoals) and not any(still.completed)   # the right step, not carried out
    assert wrong.valid and not any(wrong.valid)         # the plan's last step, named first, from the start
    assert plain.valid is None and "valid" not in plain.as_dict() and oracle.as_dict()["valid"] == oracle.valid
    reports = [{"results": [r.as_dict() for r in (oracle, still, wrong)]}]
    n = lambda r: len(r.subgoals)
    assert choice_kinds(reports) == {"valid, completed": n(oracle), "valid, not completed": n(still),
                                     "not a valid next step": n(wrong)}
    assert all(wrong.recoverable) and dead_ends(reports) == {"no valid step left": 0, "a valid step left": n(wrong)}


def test_a_judged_episode_tells_a_scene_no_step_can_finish(paint_block):
    from hip_lite.planners.evaluation import dead_ends
    task = paint_block.sample_tasks("unseen", 1, 0)[0]
    assert "place white block in gray bowl" in paint_block.plan_of(task)    # the white block is to be painted gray
    with paint_block.make_env() as env:
        env.reset(task)   # a bowl of this scene's layout whose colour the goal does not ask for
        wrong = next(c for c in env.bowls.values() if f"place white block in {c} bowl" not in paint_block.plan_of(task))
        episode = run_episode(paint_block, env, DoesFirst(f"place white block in {wrong} bowl"), task, judge=True)
    # painted a wrong colour first (not a valid step, judged in the scene before it); from then on no step of the plan is valid
    assert episode.valid[0] is False and episode.recoverable[0] is True and episode.completed[0]
    assert len(episode.subgoals) > 1 and not any(episode.recoverable[1:]) and episode.success < 1.0
    ends = dead_ends([{"results": [episode.as_dict()]}])
    assert ends == {"no valid step left": len(episode.subgoals) - 1, "a valid step left": 1}
