"""Notebook 10's arithmetic (`report.runtime`): per-subgoal seconds, planning time, episode time, FLOPs."""
import torch

from hip_lite.report import runtime


def _report():
    def timing(**seconds):
        return {k: {"total_s": v, "calls": 1, "mean_s": v} for k, v in seconds.items()}
    results = [{"subgoals": ["a", "b"], "timing": timing(candidate_generation=0.2, visual_planning=2.0, action_execution=0.4)},
               {"subgoals": ["c", "d"], "timing": timing(candidate_generation=0.2, visual_planning=1.0, action_execution=0.2)}]
    return {"env": "paint-block", "subgoals_attempted": 4, "results": results,
            "timing": timing(candidate_generation=0.4, visual_planning=3.0, action_execution=0.6)}


def test_runtime_row_divides_each_component_by_the_subgoals_planned():
    row = runtime.runtime_row(_report())
    assert row["per_subgoal"]["visual_planning"] == 0.75 and row["per_subgoal"]["candidate_generation"] == 0.1
    assert row["per_subgoal"]["subgoal_classification"] == 0.0          # a component never timed counts nothing
    assert abs(row["planning_per_subgoal"] - 0.85) < 1e-12              # execution is not planning
    assert abs(row["episode"] - 2.0) < 1e-12 and row["subgoals_per_episode"] == 2.0
    assert runtime.episode_lengths(_report()) == [(2, 2.6), (2, 1.4)]
    assert len(runtime.runtime_lines([row])) == 3                       # header, ours, the paper's


def test_flops_of_a_linear_layer_are_two_per_multiply_add():
    layer = torch.nn.Linear(8, 4, bias=False)
    flops, out = runtime.count_flops(lambda: layer(torch.ones(3, 8)))
    assert flops == 2 * 3 * 8 * 4 and out.shape == (3, 4)
    assert runtime.parameters(layer, None) == 32
