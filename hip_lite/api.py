"""HiP from Python, for your own notebook or script: load a domain's planner, run it on a goal, keep the GIF.

    from hip_lite import api
    hip = api.load("kitchen-tasks")                 # HiP with the domain's released models
    episode = hip.run("open microwave, turn top knob, turn on light, and open left drawer")
    print(episode.success, episode.subgoals)
    episode.save_gif("hip.gif")

`python -m hip_lite demo` is this, from the command line.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hip_lite.envs import get_domain
from hip_lite.planners import make_planner
from hip_lite.planners.episodes import EpisodeResult, run_episode
from hip_lite.report.visualize import episode_animation, write_gif


@dataclass
class Episode:
    """One executed task: the goal, what the planner did (`result`), and its animation."""
    result: EpisodeResult

    @property
    def goal(self) -> str:
        return self.result.goal

    @property
    def success(self) -> float:
        """1.0 when the goal holds at the end (kitchen-tasks: the fraction of its subtasks that do)."""
        return self.result.success

    @property
    def subgoals(self) -> list[str]:
        return self.result.subgoals

    def save_gif(self, path: str | Path) -> Path:
        """Write the episode as a GIF: each subgoal's observation, video plan and execution side by side."""
        return write_gif(episode_animation(self.result.clips, self.result.goal), path)


class Agent:
    """A planner bound to its domain; `run` plays one task in a fresh simulator."""

    def __init__(self, env: str, planner: str = "hip"):
        self.domain = get_domain(env)
        self.planner = make_planner(planner, env)

    def task(self, goal: str | None = None, seed: int = 0):
        """The task for `goal` (its layout drawn from `seed`); without a goal, the unseen task `seed` draws
        (the same task for the same seed)."""
        if seed < 0:
            raise ValueError("seed must be non-negative")
        if goal is None:
            return self.domain.sample_tasks("unseen", 1, seed)[0]
        if not goal.strip():
            raise ValueError("the goal is empty; give a goal text, or none for an unseen task")
        return self.domain.task_from_goal(goal, seed)

    def run(self, goal: str | None = None, seed: int = 0) -> Episode:
        """Plan, execute and replan until the goal holds, the planner stops or the subgoal budget is spent."""
        task = self.task(goal, seed)
        with self.domain.make_env() as env:
            return Episode(run_episode(self.domain, env, self.planner, task, record=True))


def load(env: str, planner: str = "hip") -> Agent:
    """The planner `planner` (default: HiP with the released models) for domain `env`; raises ValueError
    naming the valid envs or planners, and a WeightsError when a released model is missing."""
    return Agent(env, planner)
