"""Table 1's baselines: Transformer BC through `evaluate` on every domain, the others on one, their
training, their closed loop and the registries.

The baselines are not released yet, so these tests run their ci runs: a cache and a weights folder of
their own, holding only the released LM that the baselines read w through.
"""
import json

import numpy as np
import pytest
import torch

from conftest import weights_with_only_the_lm
from hip_lite import cli
from hip_lite.baselines import action_diffuser, gato, trajectory_transformer, transformer_bc
from hip_lite.baselines.demonstrations import action_errors, action_sequences, load_demonstrations
from hip_lite.core.timing import Timer
from hip_lite.core.weights import WeightsError
from hip_lite.envs import DOMAINS
from hip_lite.models import TRAINABLE, train_model
from hip_lite.planners import PLANNERS, ClosedLoopPlan, make_planner
from hip_lite.task import language


BASELINES = {   # train name -> (its config, its network, its policy)
    "transformer-bc": (transformer_bc.transformer_bc_config, transformer_bc.TransformerBC,
                       transformer_bc.TransformerBCPolicy),
    "gato": (gato.gato_config, gato.Gato, gato.GatoPolicy),
    "trajectory-transformer": (trajectory_transformer.trajectory_transformer_config,
                               trajectory_transformer.TrajectoryTransformer, trajectory_transformer.TrajectoryTransformerPolicy),
    "action-diffuser": (action_diffuser.action_diffuser_config, action_diffuser.ActionDiffuser,
                        action_diffuser.ActionDiffuserPolicy),
}


def test_the_registries_and_the_help_list_the_baselines(capsys):
    assert set(BASELINES) <= set(PLANNERS) & set(TRAINABLE)
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    listed = dict(line.split(": ", 1) for line in capsys.readouterr().out.splitlines()
                  if line.startswith(("planners: ", "models: ")))
    assert all(name in listed[k].split(", ") for name in BASELINES for k in ("planners", "models"))


@pytest.mark.parametrize("name", list(BASELINES))
def test_ci_training_lowers_the_loss_and_beats_an_untrained_policy_on_unseen_tasks(ci_runs, name):
    config, network, policy = BASELINES[name]
    result = train_model(name, "paint-block", "ci")
    cfg = config("paint-block", "ci")
    assert result.done and result.log.steps_done == cfg.steps
    assert result.log.smoothed(20)[-1] < 0.9 * result.log.smoothed(20)[0]
    lm = language.load_released()
    torch.manual_seed(1)
    untrained = network(cfg, lm.cfg.dim)
    untrained.load_state_dict({**untrained.state_dict(), **dict(result.model.named_buffers())})   # the same units
    held_out = load_demonstrations("paint-block", 2, split="unseen")
    mean_action = load_demonstrations("paint-block", cfg.train_tasks).actions.reshape(-1, 7).mean(0)
    trained, fresh = (action_errors(policy(net, lm).predict, held_out, mean_action)
                      for net in (result.model, untrained))
    assert trained["joint_mse"] < fresh["joint_mse"], (trained, fresh)


def test_action_sequences_hold_still_past_the_clip():
    demos = load_demonstrations("paint-block", 1)
    sequences = action_sequences(demos, 15)
    steps = demos.steps
    assert sequences.shape == (len(demos.subgoals), steps + 14, 7)
    assert torch.equal(sequences[:, :steps], torch.from_numpy(demos.actions))
    assert (sequences[:, steps:, :6] == 0).all()
    assert torch.equal(sequences[:, steps:, 6], sequences[:, steps - 1:steps, 6].expand(-1, 14))


@pytest.mark.parametrize("env", list(DOMAINS))
def test_evaluate_runs_transformer_bc_on_every_domain_with_json(ci_runs, env, capsys):
    """Through the command line, as HiP: the same report; one policy query and one step per action, T-1 per subgoal."""
    assert cli.main(["evaluate", "--env", env, "--planner", "transformer-bc", "--tasks", "1", "--scale", "ci",
                     "--json"]) == 0
    out = capsys.readouterr()
    report = json.loads(out.out)
    assert {"env", "planner", "split", "tasks", "seed", "success_rate", "progress_rate", "results",
            "timing"} <= set(report)
    assert report["env"] == env and report["planner"] == "transformer-bc" and len(report["results"]) == 1
    attempts = report["subgoals_attempted"]
    assert attempts == len(report["results"][0]["subgoals"]) > 0
    timing = report["timing"]
    assert timing["action_planning"]["calls"] == timing["action_execution"]["calls"] == 15 * attempts
    assert "using its ci run" in out.err


def test_evaluate_runs_gato_one_action_per_frame_with_its_history(ci_runs, capsys):
    assert cli.main(["evaluate", "--env", "paint-block", "--planner", "gato", "--tasks", "1", "--scale", "ci",
                     "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    attempts = report["subgoals_attempted"]
    assert report["planner"] == "gato" and attempts > 0
    assert report["timing"]["action_planning"]["calls"] == 15 * attempts


def test_trajectory_transformer_bins_round_trip_to_within_a_bin():
    cfg = trajectory_transformer.trajectory_transformer_config("paint-block", "ci")
    net = trajectory_transformer.TrajectoryTransformer(cfg, 8)
    net.low.fill_(-0.1), net.high.fill_(0.1)
    actions = torch.cat([torch.rand(50, 6) * 0.2 - 0.1, (torch.rand(50, 1) > 0.5).float()], dim=1)
    back = net.to_actions(net.to_bins(actions))
    assert (back[:, :6] - actions[:, :6]).abs().max() <= 0.2 / cfg.bins / 2 + 1e-6
    assert torch.equal(back[:, 6], actions[:, 6])


def test_gato_reads_the_attempt_so_far_and_nothing_after_a_step():
    """Causal: step j's output does not change with later frames or with a_j itself; it does with earlier frames."""
    cfg = gato.gato_config("paint-block", "ci")
    torch.manual_seed(0)
    net = gato.Gato(cfg, 8).eval()
    rng = np.random.default_rng(0)
    frames = torch.from_numpy(rng.integers(0, 255, (1, 4, 48, 64, 3), dtype=np.uint8))
    actions = torch.from_numpy(rng.normal(size=(1, 4, 7)).astype(np.float32))
    words, mask, real = torch.randn(1, 3, 8), torch.ones(1, 3, dtype=torch.bool), torch.ones(1, 4, dtype=torch.bool)
    out = net(frames, actions, real, words, mask)
    later, own, earlier = frames.clone(), actions.clone(), frames.clone()
    later[:, 3], own[:, 1], earlier[:, 0] = 255 - later[:, 3], own[:, 1] + 1, 255 - earlier[:, 0]
    assert torch.allclose(net(later, actions, real, words, mask)[:, :3], out[:, :3], atol=1e-5)
    assert torch.allclose(net(frames, own, real, words, mask)[:, :2], out[:, :2], atol=1e-5)
    assert not torch.allclose(net(earlier, actions, real, words, mask)[:, 1:], out[:, 1:], atol=1e-5)


@pytest.mark.parametrize("name", ["action-diffuser", "trajectory-transformer"])
def test_evaluate_runs_the_action_planners_replanning_every_five_actions(ci_runs, name, capsys):
    assert cli.main(["evaluate", "--env", "paint-block", "--planner", name, "--tasks", "1",
                     "--scale", "ci", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    attempts = report["subgoals_attempted"]
    assert report["planner"] == name and attempts > 0
    timing = report["timing"]
    assert timing["action_planning"]["calls"] == 3 * attempts          # 15 actions per attempt, sampled 5 at a time
    assert timing["action_execution"]["calls"] == 3 * attempts


@pytest.mark.parametrize("name", list(BASELINES))
def test_without_a_release_full_scale_names_the_command_that_trains_it(ci_runs, name):
    with pytest.raises(WeightsError, match=f"train {name} --env kitchen-tasks --scale full --release"):
        make_planner(name, "kitchen-tasks", "full")


def test_a_release_of_another_config_is_named_not_replaced_by_the_ci_run(tmp_path, monkeypatch):
    monkeypatch.setenv("HIP_LITE_WEIGHTS", str(weights_with_only_the_lm(tmp_path / "weights")))
    monkeypatch.setenv("HIP_LITE_CACHE", str(tmp_path / "cache"))
    stale = transformer_bc.TransformerBC(transformer_bc.transformer_bc_config("kitchen-tasks", "full"), 128)
    transformer_bc.MODEL.save("transformer_bc-kitchen-tasks", stale.state_dict(), {"dim": 1}, "kitchen-tasks")
    with pytest.raises(WeightsError, match="another config"):
        make_planner("transformer-bc", "kitchen-tasks", "ci")
    assert not (tmp_path / "cache").exists()    # nothing trained


def test_at_ci_scale_a_release_is_what_the_planner_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HIP_LITE_WEIGHTS", str(weights_with_only_the_lm(tmp_path / "weights")))
    monkeypatch.setenv("HIP_LITE_CACHE", str(tmp_path / "cache"))
    cfg, lm = transformer_bc.transformer_bc_config("kitchen-tasks", "full"), language.load_released()
    released = transformer_bc.TransformerBC(cfg, lm.cfg.dim)
    transformer_bc.MODEL.save("transformer_bc-kitchen-tasks", released.state_dict(),
                              transformer_bc.MODEL.identity(cfg, released, lm), "kitchen-tasks")
    planner = make_planner("transformer-bc", "kitchen-tasks", "ci")
    assert planner.policy.net.cfg == cfg and "ci run" not in capsys.readouterr().err
    assert not (tmp_path / "cache").exists()    # nothing trained


def test_the_padding_after_a_subgoal_changes_nothing():
    """The network cuts the word tokens after a batch's longest subgoal: each row predicts as it would alone."""
    torch.manual_seed(0)
    net = transformer_bc.TransformerBC(transformer_bc.transformer_bc_config("paint-block", "full"), 16).eval()
    images, words = torch.randint(0, 255, (3, 48, 64, 3), dtype=torch.uint8), torch.randn(3, 12, 16)
    mask = torch.arange(12)[None] < torch.tensor([[5], [7], [3]])
    with torch.no_grad():
        together = net(images, words, mask)
        alone = torch.cat([net(images[i:i + 1], words[i:i + 1], mask[i:i + 1]) for i in range(3)])
    assert torch.allclose(together, alone, atol=1e-5)


def test_a_closed_loop_plan_asks_its_policy_on_each_new_frame(paint_block, paint_env):
    """Chunks of 4 actions over a subgoal's 15 steps: asked 4 times, each with the frame the last chunk ended on."""
    obs = paint_env.reset(paint_block.sample_tasks("unseen", 1, 0)[0])
    seen = []

    def act(frame):
        seen.append(frame)
        return np.zeros((4, 7))

    plan = ClosedLoopPlan("place white block in red bowl", act=act, steps=15)
    timer = Timer()
    frames, states = plan.execute(paint_env, obs, timer, record=True)
    assert len(frames) == len(states) == 16 and plan.actions.shape == (15, 7)
    assert [id(f) for f in seen] == [id(frames[i]) for i in (0, 4, 8, 12)]
    assert timer.summary()["action_planning"]["calls"] == 4


def test_the_full_model_fits_a_release():
    """<= 25 MB per released model (fp16)."""
    net = transformer_bc.TransformerBC(transformer_bc.transformer_bc_config("paint-block", "full"), 128)
    assert sum(t.numel() * 2 for t in net.state_dict().values() if t.is_floating_point()) <= 25e6
    assert torch.isfinite(net(torch.zeros(2, 48, 64, 3, dtype=torch.uint8), torch.zeros(2, 12, 128),
                              torch.ones(2, 12, dtype=torch.bool))).all()


def test_the_data_budget_is_read_from_the_released_records(isolated_outputs):
    from hip_lite.core.weights import save_weights
    from hip_lite.report import baselines as budgets

    (isolated_outputs / "weights").mkdir()
    save_weights("gato-kitchen-tasks", torch.nn.Linear(2, 1).state_dict(), {"train_tasks": 1000, "batch_size": 64},
                 retrain_command="python -m hip_lite train gato", half=False,
                 training_curve={"steps": [99, 7999], "loss": [1.0, 0.1], "seconds": [6.0, 600.0]})
    assert budgets.training_budget("gato-kitchen-tasks") == {"train_tasks": 1000, "steps": 8000, "batch_size": 64,
                                                             "examples_drawn": 512000, "training_minutes": 10.0}
    rows = {r["model"]: r["budget"] for r in budgets.budget_rows("kitchen-tasks")}
    assert rows["gato"]["steps"] == 8000 and rows["transformer-bc"] is None   # not released here
    assert set(budgets.BASELINES) - {"saycan"} == set(rows) - set(budgets.HIP_MODELS.values())   # not on kitchen-tasks
    assert "saycan" in {r["model"] for r in budgets.budget_rows("paint-block")}
    lines = budgets.budget_lines(budgets.budget_rows("kitchen-tasks"))
    assert "512,000" in next(l for l in lines if l.startswith("gato")) and "not released yet" in lines[-1]


def test_table_1s_baseline_rows_sit_beside_hips():
    from hip_lite.report.paper import PAPER_BASELINES, paper_success

    assert set(BASELINES) <= set(PAPER_BASELINES)
    assert paper_success("gato", "kitchen-tasks", "unseen") == (66.8, 12.2)
    assert paper_success("action-diffuser", "paint-block", "seen") == (21.6, 2.6)
    assert paper_success("saycan", "kitchen-tasks", "seen") is None       # the paper does not run it there
    assert paper_success("hip", "paint-block", "unseen") == (72.8, 1.7)   # HiP's rows: the domains' settings
