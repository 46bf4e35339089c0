"""SayCan (Table 1): the skill's labels and scripted motion complete subgoals given the right pixels, its network's
shapes and training, and where it runs."""
import numpy as np
import pytest
import torch

from hip_lite.baselines import saycan
from hip_lite.envs import get_domain
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners import make_planner
from hip_lite.planners.saycan import scripted_motion


@pytest.mark.parametrize("env_name", saycan.DOMAINS)
def test_the_demonstrations_pixels_through_the_scripted_motion_complete_the_subgoal(env_name):
    """The labels the network learns and the motion planner that executes them agree: the oracle's own pick and
    place, as pixels, carried out by depth lookup and the six waypoints, do what the oracle's trajectory does."""
    domain, done = get_domain(env_name), []
    with domain.make_env() as env:
        for task in domain.sample_tasks("unseen", 6, 0):
            env.reset(task)
            subgoal = env.next_subgoal()
            pixels = saycan.skill_labels(env_name, oracle_states(env, subgoal, 16)[None])[0]
            assert (pixels >= 0).all()
            env.execute(scripted_motion(env, pixels, domain.carry_z), render=False)
            done.append(env.subgoal_done(subgoal))
    assert np.mean(done) >= 5 / 6, done


def test_the_affordance_net_maps_a_frame_and_words_to_two_heatmaps():
    torch.manual_seed(0)
    net = saycan.AffordanceNet(saycan.SayCanConfig(width=8), text_dim=12)
    images = torch.randint(0, 255, (3, 48, 64, 3), dtype=torch.uint8)
    words, mask = torch.randn(3, 5, 12), torch.tensor([[True] * 5, [True] * 2 + [False] * 3, [True] * 4 + [False]])
    out = net(images, words, mask)
    assert out.shape == (3, 2, 48, 64) and torch.isfinite(out).all()
    masked = words.clone()
    masked[1, 2:] = 100.0                 # padding must not matter
    assert torch.allclose(net(images, masked, mask)[1], out[1], atol=1e-5)
    assert not torch.allclose(net(images, words.flip(0), mask.flip(0))[0], out[0])   # the words do


def test_saycan_runs_where_the_paper_runs_it():
    with pytest.raises(ValueError, match="kitchen-tasks"):
        make_planner("saycan", "kitchen-tasks", "ci")
    with pytest.raises(ValueError, match="pick-and-place"):
        saycan.train_saycan(saycan.saycan_config("kitchen-tasks", "ci"), None)


def test_ci_training_lowers_the_loss_and_the_planner_runs_in_the_closed_loop(ci_runs):
    from hip_lite.planners.evaluation import evaluate
    from hip_lite.task import language

    run = saycan.train_saycan(saycan.saycan_config("paint-block", "ci"), language.load_released())
    loss = run.log.smoothed(10)
    assert run.done and loss[-1] < 0.8 * loss[0]          # from ~2 log(3072): it learns where things are
    report = evaluate("paint-block", "saycan", "unseen", 1, scale="ci")
    assert report["subgoals_attempted"] >= 1 and {"candidate_generation", "subgoal_classification"} <= set(report["timing"])
