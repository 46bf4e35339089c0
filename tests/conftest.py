import contextlib
import io
from types import SimpleNamespace

import pytest

from hip_lite.envs import get_domain


def domain_fixtures(env: str, domain_name: str, env_name: str):
    """Two fixtures for the domain `env`: the domain itself (`domain_name`, one per session) and a fresh
    environment of it for each test (`env_name`), closed afterwards."""
    @pytest.fixture(scope="session", name=domain_name)
    def domain():
        return get_domain(env)

    @pytest.fixture(name=env_name)
    def environment():
        with get_domain(env).make_env() as made:
            yield made
    return domain, environment


paint_block, paint_env = domain_fixtures("paint-block", "paint_block", "paint_env")
arrange, arrange_env = domain_fixtures("object-arrange", "arrange", "arrange_env")
kitchen, kitchen_env = domain_fixtures("kitchen-tasks", "kitchen", "kitchen_env")


@pytest.fixture()
def isolated_outputs(tmp_path, monkeypatch):
    """Cache, runs and weights folders inside tmp_path, so tests never touch the repository's."""
    for var, sub in (("HIP_LITE_CACHE", "cache"), ("HIP_LITE_RUNS", "runs"), ("HIP_LITE_WEIGHTS", "weights")):
        monkeypatch.setenv(var, str(tmp_path / sub))
    return tmp_path


def weights_with_only_the_lm(folder):
    """A weights folder holding the released LM alone (what the baselines read w through)."""
    import shutil

    from hip_lite import PACKAGE_DIR

    folder.mkdir()
    for path in (PACKAGE_DIR / "weights").glob("language_model.*"):
        shutil.copy(path, folder)
    return folder


@pytest.fixture(scope="module")
def ci_runs(tmp_path_factory):
    """The artifact cache the baselines' ci runs train into, and weights with nothing released but the LM
    (per test module: the variables are restored after it)."""
    root = tmp_path_factory.mktemp("baselines")
    weights_with_only_the_lm(root / "weights")
    patch = pytest.MonkeyPatch()
    for var, value in (("HIP_LITE_CACHE", root / "cache"), ("HIP_LITE_WEIGHTS", root / "weights"),
                       ("HIP_LITE_PROGRESS", "0")):
        patch.setenv(var, str(value))
    yield root
    patch.undo()


def flushes_denormals() -> bool:
    """Whether this process flushes denormal floats to zero (importing the video model switches it on: test_layout)."""
    import torch
    return (torch.tensor([1e-39]) * 1.0).item() == 0.0


def cli_in_process(*args):
    """`python -m hip_lite ARGS` in this process (a new interpreter per call cost ~2-3 s of imports each):
    its exit status and what it printed. `test_cli.test_the_entry_point_runs_the_command_line` runs the real one."""
    from hip_lite.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(list(args))
        except SystemExit as exc:   # argparse's own errors and --help
            status = exc.code
    return SimpleNamespace(returncode=status, stdout=out.getvalue(), stderr=err.getvalue())
