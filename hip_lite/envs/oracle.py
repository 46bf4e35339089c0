"""The scripted oracle: IK waypoints -> a T-step joint trajectory per subgoal.

The oracle may read privileged simulator state (object poses); it is how the datasets are made
and the upper bound every learned planner is compared with.
"""
from __future__ import annotations

import numpy as np

from hip_lite.envs.base import Domain, TabletopEnv, Waypoint
from hip_lite.envs.clips import Clip, execute_recorded
from hip_lite.envs.robot import actions_from_states


SEGMENT_OVERHEAD_M = 0.06   # each segment costs this much "distance" when allotting steps


def allot_steps(lengths: list[float], transitions: int) -> list[int]:
    """Split `transitions` control steps over segments in proportion to length (>= 1 each)."""
    if transitions < len(lengths):
        raise ValueError(f"{transitions} steps cannot cover {len(lengths)} waypoint segments; raise T")
    weights = np.asarray(lengths) + SEGMENT_OVERHEAD_M
    spare = transitions - len(lengths)
    raw = weights / weights.sum() * spare
    steps = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - steps))[: spare - steps.sum()]:  # largest remainders get the rest
        steps[i] += 1
    return list(steps + 1)


def waypoint_states(env: TabletopEnv, waypoints: list[Waypoint], T: int) -> np.ndarray:
    """States s_1..s_T (T, 7): s_1 is the current state, then straight tip lines between waypoints."""
    robot = env.robot
    q = robot.joint_angles()
    start = robot.tip_pose()[0]
    points = [start] + [np.asarray(w.position) for w in waypoints]
    lengths = [float(np.linalg.norm(b - a)) for a, b in zip(points[:-1], points[1:])]
    states = [robot.state()]
    suction = robot.suction_on
    for seg, n in enumerate(allot_steps(lengths, T - 1)):
        a, b = points[seg], points[seg + 1]
        for k in range(1, n + 1):
            q = robot.ik(a + (b - a) * k / n, q)
            on = waypoints[seg].suction if k == n else suction
            states.append(np.append(q, float(on)))
        suction = waypoints[seg].suction
    return np.array(states)


def oracle_states(env: TabletopEnv, subgoal: str, T: int) -> np.ndarray:
    """The oracle's T-step state trajectory for `subgoal` from the current simulator state."""
    return waypoint_states(env, env.subgoal_waypoints(subgoal), T)


def oracle_episode(domain: Domain, env: TabletopEnv, task, T: int) -> tuple[str, float, list[Clip]]:
    """The oracle's execution of `task`, every frame rendered: (goal text, success, one Clip per subgoal).
    What the datasets are cut from; the closed loop (`planners.episodes`) runs any planner instead."""
    obs, clips = env.reset(task), []
    for _ in range(domain.max_subgoals):
        if env.success() >= 1.0 or (subgoal := env.next_subgoal()) is None:
            break
        frames, states = execute_recorded(env, obs, actions_from_states(oracle_states(env, subgoal, T)))
        obs = frames[-1]
        clips.append(Clip(subgoal, np.stack(frames), np.stack(states).astype(np.float32)))
    return domain.goal_text(task), float(env.success()), clips


def imagined_rollout(env: TabletopEnv, subgoal: str, obs: np.ndarray, T: int) -> np.ndarray:
    """The oracle's rendered trajectory (T,H,W,3) for `subgoal` from the current state, which is then
    restored: a perfect video plan. Raises ValueError when the oracle has no plan from here."""
    states = oracle_states(env, subgoal, T)
    snap = env.snapshot()
    video = np.stack([obs] + env.execute(actions_from_states(states)))
    env.restore(snap)
    return video


def accepts_next(env: TabletopEnv, subgoal: str, T: int) -> bool:
    """Whether the oracle accepts `subgoal` as a valid next step from the current state: a subgoal of the
    task's plan whose effect does not hold yet, which the oracle can carry out from here, and after which
    the oracle still completes the task (painting gray before green does; stacking on a block still on the
    table does not). The state is restored."""
    if subgoal not in env.plan() or env.subgoal_done(subgoal):
        return False
    snap = env.snapshot()
    try:
        env.execute(actions_from_states(oracle_states(env, subgoal, T)), render=False)
        if not env.subgoal_done(subgoal):
            return False
        for _ in range(env.domain.max_subgoals):
            if env.success() >= 1.0 or (step := env.next_subgoal()) is None:
                break
            env.execute(actions_from_states(oracle_states(env, step, T)), render=False)
        return env.success() >= 1.0
    except ValueError:        # the oracle has no plan for it (or for a later step) from this scene
        return False
    finally:
        env.restore(snap)
