"""UniPi (Table 1's video planner, baselines/unipi.py): HiP's video model reading the goal, in closed loop."""
import numpy as np
import torch

from hip_lite.baselines import unipi
from hip_lite.core.text import GOAL_TOKENS
from hip_lite.envs import get_domain
from hip_lite.models import train_model
from hip_lite.planners import make_planner
from hip_lite.planners.episodes import run_episode
from hip_lite.visual import noise_model, video_diffusion


def test_unipi_reads_the_goal_not_the_subgoal_and_runs_in_closed_loop():
    env = "kitchen-tasks"
    hip_cfg, cfg = noise_model.diffusion_config(env, "ci"), unipi.unipi_config(env, "ci")
    assert cfg.condition == "goal" and hip_cfg.condition == "subgoal"
    stand_in = torch.nn.Linear(1, 1)   # for the autoencoder's and the LM's fingerprints
    assert "condition" not in noise_model.identity(hip_cfg, stand_in, stand_in)   # HiP's releases keep their identity
    result = train_model("unipi", env, "ci")
    log = result.log.smoothed(10)
    assert result.done and log[-1] < 0.8 * log[0], "UniPi's loss did not fall"
    assert video_diffusion.text_tokens(cfg, None).length == GOAL_TOKENS
    planner, domain = make_planner("unipi", env, "ci"), get_domain(env)
    texts = []
    plan = planner.video.plan
    planner.video.plan = lambda obs, words, **kw: texts.extend(words) or plan(obs, words, **kw)
    task = domain.sample_tasks("unseen", 1, 0)[0]
    with domain.make_env() as sim:
        episode = run_episode(domain, sim, planner, task)
    assert len(episode.subgoals) > 0 and set(texts) == {domain.goal_text(task)}   # every plan from the goal alone
    assert episode.timer.calls["visual_planning"] == episode.timer.calls["action_planning"] == len(episode.subgoals)
    assert np.isfinite(episode.progress)
