import json
import re
import subprocess
import sys

import pytest

from conftest import cli_in_process
from hip_lite import REPO_ROOT

run_cli = cli_in_process


def run_cli_process(*args):
    """`python -m hip_lite ARGS` in a new interpreter: the real entry point, and a process of its own for commands
    that load the video model (it switches its process to flushing denormal floats: see test_layout)."""
    return subprocess.run([sys.executable, "-m", "hip_lite", *args], capture_output=True, text=True,
                          cwd=REPO_ROOT, timeout=300)


def test_the_entry_point_runs_the_command_line():
    out = run_cli_process("fly")
    assert out.returncode == 2 and "invalid choice" in out.stderr and "Traceback" not in out.stderr


def test_evaluate_oracle_json():
    out = run_cli("evaluate", "--env", "paint-block", "--planner", "oracle", "--split", "unseen",
                  "--tasks", "3", "--seed", "0", "--scale", "ci", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert {"env", "planner", "split", "tasks", "seed", "success_rate", "results", "timing"} <= set(report)
    assert report["success_rate"] == 1.0 and len(report["results"]) == 3
    assert report["subgoals_completed"] == report["subgoals_attempted"] > 0
    assert report["progress_rate"] == 1.0 and all(r["progress"] == 1.0 for r in report["results"])
    assert all({"goal", "success"} <= set(r) for r in report["results"])
    assert {"action_planning", "action_execution"} <= set(report["timing"])


@pytest.mark.parametrize("args, needle", [
    (["evaluate", "--env", "nope", "--planner", "oracle"], "unknown env"),
    (["evaluate", "--env", "paint-block", "--planner", "nope"], "unknown planner"),
    (["evaluate", "--env", "paint-block", "--planner", "oracle", "--split", "test"], "unknown split"),
    (["evaluate", "--env", "paint-block", "--planner", "oracle", "--scale", "huge"], "unknown scale"),
    (["demo", "--env", "paint-block", "--goal", "make tea"], "unknown word"),
    (["reproduce", "--only", "99"], "no notebook matches"),
    (["reproduce", "--scale", "full", "--only", "03", "--env", "nope"], "unknown env"),
    (["train", "world-model", "--env", "paint-block"], "unknown model"),
    (["evaluate", "--env", "paint-block", "--planner", "oracle", "--seed", "-1"], "non-negative"),
    (["fly"], "invalid choice"),
])
def test_bad_input_is_one_line_without_traceback(args, needle):
    out = run_cli(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr


@pytest.mark.parametrize("goal", [
    "in brown box, stack pink block on red block and place blue block left of them",
    "stack pink block on yellow block and place green block right of them",    # the paper's own example (section 3)
])
def test_demo_writes_a_gif(tmp_path, goal):
    gif = tmp_path / "demo.gif"
    out = run_cli("demo", "--env", "paint-block", "--planner", "oracle", "--goal", goal, "--out", str(gif))
    assert out.returncode == 0, out.stderr
    assert gif.read_bytes()[:6] == b"GIF89a" and "success: 1.00" in out.stdout
    assert "goal: in brown box, " in out.stdout    # the build goes in the brown box either way


@pytest.mark.slow
def test_demo_runs_hip_by_default(tmp_path):
    gif = tmp_path / "demo.gif"
    out = run_cli_process("demo", "--env", "kitchen-tasks", "--out", str(gif))
    assert out.returncode == 0, out.stderr
    assert gif.read_bytes()[:6] == b"GIF89a" and "planner: hip\n" in out.stdout


def test_readme_and_ci_run_the_same_test_command():
    readme = (REPO_ROOT / "README.md").read_text()
    commands = re.findall(r"pytest[^`\n]*--nbval[^`\n]*", readme)
    assert commands, "README names no test command"
    ci = (REPO_ROOT / ".ci" / "run").read_text()
    assert all(c.strip() in ci for c in commands)


def test_per_domain_notebooks_run_once_per_domain_at_full_scale():
    from hip_lite.envs import DOMAINS
    from hip_lite.report.notebook_runner import NOTEBOOK_DIR, PER_DOMAIN, list_notebooks, notebook_runs

    for stem in PER_DOMAIN:
        book = NOTEBOOK_DIR / f"{stem}.ipynb"
        parameters = next(c for c in json.loads(book.read_text())["cells"]
                          if "parameters" in c["metadata"].get("tags", []))
        assert "env_name = " in "".join(parameters["source"]), f"{stem} has no env_name parameter"
        runs = notebook_runs(book, "full")
        assert [p["env_name"] for _, p in runs] == list(DOMAINS)
        assert len({name for name, _ in runs}) == len(DOMAINS)      # one executed copy per domain
        assert notebook_runs(book, "full", ["kitchen-tasks"])[0][1]["env_name"] == "kitchen-tasks"
        assert notebook_runs(book, "ci") == [(book.name, {"scale": "ci"})]   # ci keeps the defaults
    others = [b for b in list_notebooks() if b.stem not in PER_DOMAIN]
    assert others and all(notebook_runs(b, "full") == [(b.name, {"scale": "full"})] for b in others)


def test_help_lists_the_valid_names():
    out = run_cli("--help")
    assert out.returncode == 0
    for name in ("kitchen-tasks", "hip-oracle-subgoals", "unseen", "full", "video-diffusion"):
        assert name in out.stdout, name
    assert "kitchen-tasks" in run_cli("evaluate", "--help").stdout


def test_no_arguments_prints_the_usage():
    out = run_cli()
    assert out.returncode == 2 and "usage: python -m hip_lite" in out.stdout and "evaluate" in out.stdout


def test_plain_evaluate_reports_progress_like_the_json():
    out = run_cli("evaluate", "--env", "paint-block", "--planner", "oracle", "--tasks", "2")
    assert out.returncode == 0, out.stderr
    assert "success rate 1.000, progress rate 1.000" in out.stdout and "subgoals completed" in out.stdout
    assert "2/2" in out.stderr   # the episode bar


@pytest.mark.slow
def test_the_readme_api_snippet_runs(tmp_path):
    """In its own process: the video model switches the process to flushing denormals (see test_layout)."""
    readme = (REPO_ROOT / "README.md").read_text()
    snippet = readme.split("## What to run first", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    out = subprocess.run([sys.executable, "-c", snippet], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    assert re.match(r"[01]\.\d+ \['", out.stdout) and (tmp_path / "hip.gif").read_bytes()[:6] == b"GIF89a"


def test_reproduce_keeps_only_the_widget_state_its_outputs_show():
    """A notebook executed warm must not carry the progress bars of an earlier cold run in its metadata."""
    import nbformat
    from hip_lite.report.notebook_runner import WIDGET_STATE, WIDGET_VIEW, prune_widget_state

    state = {"a1": {"state": {"layout": "IPY_MODEL_b2", "children": ["IPY_MODEL_c3"]}}, "b2": {"state": {}},
             "c3": {"state": {"style": "IPY_MODEL_d4"}}, "d4": {"state": {}}, "e5": {"state": {"layout": "IPY_MODEL_f6"}},
             "f6": {"state": {}}}
    book = nbformat.v4.new_notebook(metadata={"widgets": {WIDGET_STATE: {"state": state, "version_major": 2}}})
    book.cells = [nbformat.v4.new_code_cell(outputs=[nbformat.v4.new_output(
        "display_data", data={WIDGET_VIEW: {"model_id": "a1", "version_major": 2}, "text/plain": "w"})])]
    assert prune_widget_state(book) == 2
    assert sorted(book.metadata.widgets[WIDGET_STATE]["state"]) == ["a1", "b2", "c3", "d4"]
    assert prune_widget_state(nbformat.v4.new_notebook()) == 0
