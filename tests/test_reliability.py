"""Interrupts keep the work done, damaged inputs are named, bad values are refused early (issue 31)."""
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings

import pytest
import torch

from conftest import cli_in_process, flushes_denormals
from hip_lite import PACKAGE_DIR, REPO_ROOT
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.scene import tagged_weights_name
from hip_lite.core.training import TrainingInterrupted, released_run, train_resumable, without_releases
from hip_lite.core.weights import CorruptWeightsError, save_weights
from hip_lite.task.language import language_model_config

# released, and checked before any data is generated (the release of the scene these processes build)
ID_WEIGHTS = tagged_weights_name("inverse_dynamics-paint-block-resnet")
TRAIN_ID_FULL = ("train", "inverse-dynamics-resnet", "--env", "paint-block", "--scale", "full")


def cli_env(tmp_path, **extra):
    env = {**os.environ, "HIP_LITE_CACHE": str(tmp_path / "cache"), "HIP_LITE_RUNS": str(tmp_path / "runs"),
           "HIP_LITE_WEIGHTS": str(tmp_path / "weights"), "HIP_LITE_PROGRESS": "0", "OMP_NUM_THREADS": "1"}
    return {**env, **extra}


HANG = 600   # s: a guard against a hung command, not a speed bound (a ci training run takes ~1 min alone, much longer on a loaded machine)


def run_cli(tmp_path, *args, timeout=HANG, **env):
    return subprocess.run([sys.executable, "-m", "hip_lite", *args], capture_output=True, text=True,
                          cwd=REPO_ROOT, timeout=timeout, env=cli_env(tmp_path, **env))


def run_here(*args):
    """`run_cli` in this process, for commands refused before they run (a new interpreter cost ~2.5 s of imports per
    call); they must not have loaded the video model (it would flush denormal floats for every later test)."""
    before = flushes_denormals()
    result = cli_in_process(*args)
    assert before or not flushes_denormals(), f"{args} loaded the video model"
    return result


def one_line(stderr: str) -> str:
    """The one line a terminal shows (a progress bar rewrites its line with \\r), asserting it is one."""
    lines = [line.rsplit("\r", 1)[-1] for line in stderr.split("\n")]
    lines = [line for line in lines if line.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


def released_copy(tmp_path, name=ID_WEIGHTS):
    """A copy of released weights `name` in tmp_path/weights (never touch the repository's)."""
    (tmp_path / "weights").mkdir(exist_ok=True)
    for ext in (".json", ".pt"):
        shutil.copy(PACKAGE_DIR / "weights" / f"{name}{ext}", tmp_path / "weights")
    return tmp_path / "weights" / name


def flip_a_byte(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def files_under(path):
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.exists() else []


# --- 1. a corrupt release is named, retrained only on request ---------------------------------------
def test_train_names_a_corrupt_release_instead_of_retraining(tmp_path):
    flip_a_byte(released_copy(tmp_path).with_suffix(".pt"))
    out = run_cli(tmp_path, *TRAIN_ID_FULL)
    assert out.returncode == 2
    line = one_line(out.stderr)
    assert "corrupt" in line and f"hip_lite/weights/{ID_WEIGHTS}.pt over it" in line and "--retrain" in line
    assert files_under(tmp_path / "cache") == []   # no dataset generation began


def test_restore_hint_is_git_checkout_for_the_repository_copy(monkeypatch):
    from hip_lite.core import weights

    monkeypatch.delenv("HIP_LITE_WEIGHTS", raising=False)
    hint = weights._restore_hint(weights.weights_dir() / f"{ID_WEIGHTS}.pt")
    assert hint == f"restore it with: git checkout -- hip_lite/weights/{ID_WEIGHTS}.pt"


def test_retrain_flag_trains_over_a_corrupt_release(tmp_path):
    flip_a_byte(released_copy(tmp_path, "language_model").with_suffix(".pt"))
    train = ("train", "language-model", "--env", "paint-block", "--scale", "full")
    assert run_cli(tmp_path, *train).returncode == 2
    out = run_cli(tmp_path, *train, "--retrain", "--minutes", "0.001")
    assert out.returncode == 0, out.stderr
    assert "stopped early" in out.stdout and files_under(tmp_path / "cache" / "language_model.checkpoint")


def _tiny_run(cache, steps=30, warm_start=None, minutes=None, extendable=False, interrupt_at=None):
    """A linear model trained by train_resumable in a second; `interrupt_at`: SIGINT itself in that step."""
    torch.manual_seed(0)
    model = torch.nn.Linear(4, 1)

    def make_loss(_):
        def loss_fn(net, rng):
            if interrupt_at is not None and len(calls) == interrupt_at:
                os.kill(os.getpid(), signal.SIGINT)
            calls.append(1)
            x = torch.from_numpy(rng.normal(size=(8, 4))).float()
            return ((net(x) - x.sum(1, keepdim=True)) ** 2).mean()
        return loss_fn

    calls = []
    return train_resumable("tiny", {"width": 4}, "tiny-1", model, make_loss, steps, 1e-2, cache=cache,
                           minutes=minutes, extendable=extendable, warm_start=warm_start)


def test_released_run_raises_on_corrupt_weights_unless_told_not_to_use_them(isolated_outputs):
    save_weights("tiny", torch.nn.Linear(4, 1).state_dict(), {"width": 4}, retrain_command="train tiny")
    flip_a_byte(isolated_outputs / "weights" / "tiny.pt")
    cache = ArtifactCache(isolated_outputs / "cache")
    with pytest.raises(CorruptWeightsError, match="corrupt"):
        _tiny_run(cache, warm_start=released_run("tiny", {"width": 4}))
    with without_releases():
        assert _tiny_run(cache, warm_start=released_run("tiny", {"width": 4})).done


# --- 2. SIGINT / SIGTERM checkpoint and say how to resume; evaluate and reproduce leave nothing half-written
def _read_into(stream, chunks):
    for chunk in iter(lambda: stream.read1(4096), b""):
        chunks.append(chunk)


def _interrupt_when(proc, chunks, ready, sig=signal.SIGINT, group=False, limit=HANG):
    """Send `sig` to `proc` (its process group if `group`, as a terminal's Ctrl-C does) once `ready()`."""
    deadline = time.time() + limit
    while not ready() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, b"".join(chunks).decode()
    os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
    proc.wait(timeout=HANG)
    return b"".join(chunks).decode()


def _as_from_a_terminal():
    """A command started from a terminal handles Ctrl-C; one started by a background job inherits SIGINT
    ignored (and so ignores it by design), which is not what these tests are about."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _popen(tmp_path, *args, **env):
    proc = subprocess.Popen([sys.executable, "-m", "hip_lite", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, cwd=REPO_ROOT, env=cli_env(tmp_path, **env), start_new_session=True,
                            preexec_fn=_as_from_a_terminal)
    chunks = []
    threading.Thread(target=_read_into, args=(proc.stderr, chunks), daemon=True).start()
    return proc, chunks


CI_LM_STEPS = language_model_config("ci").steps   # the ci run these tests interrupt


def test_sigint_during_train_checkpoints_and_rerun_resumes(tmp_path):
    train = ("train", "language-model", "--env", "paint-block", "--scale", "ci")
    proc, chunks = _popen(tmp_path, *train, HIP_LITE_PROGRESS="1")   # the bar shows when steps run
    stderr = _interrupt_when(proc, chunks, lambda: re.search(rf" [1-9]\d*/{CI_LM_STEPS} ".encode(), b"".join(chunks)))
    assert proc.returncode == 128 + signal.SIGINT
    line = one_line(stderr)
    assert line.startswith("interrupted: language_model stopped at step ") and "rerun the same command" in line
    [ckpt] = (tmp_path / "cache" / "language_model.checkpoint").glob("*.pkl")
    step = pickle.loads(ckpt.read_bytes())["step"]
    assert line.split("step ")[1].startswith(f"{step} of {CI_LM_STEPS}") and step >= 1
    rerun = run_cli(tmp_path, *train, "--minutes", "0.001", HIP_LITE_PROGRESS="1")
    assert rerun.returncode == 0 and re.search(rf"(\d+)/{CI_LM_STEPS}", rerun.stderr)[1] == str(step)   # the bar starts there
    assert "stopped early" in rerun.stdout and step < int(re.search(r"step (\d+),", rerun.stdout)[1]) < CI_LM_STEPS


def test_sigterm_during_train_also_checkpoints(tmp_path):
    proc, chunks = _popen(tmp_path, "train", "language-model", "--env", "paint-block", "--scale", "ci",
                          HIP_LITE_PROGRESS="1")
    running = re.compile(rf" [1-9]\d*/{CI_LM_STEPS} ".encode())
    stderr = _interrupt_when(proc, chunks, lambda: running.search(b"".join(chunks)), signal.SIGTERM)
    assert proc.returncode == 128 + signal.SIGTERM and "saved a checkpoint" in one_line(stderr)


@pytest.fixture
def ctrl_c_handled():
    """SIGINT handled as in a terminal, also where the tests run from a background job (which ignores it)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_interrupted_training_resumes_bit_identically(tmp_path, ctrl_c_handled):
    whole = _tiny_run(ArtifactCache(tmp_path / "a"))
    cache = ArtifactCache(tmp_path / "b")
    with pytest.raises(TrainingInterrupted, match="stopped at step 8 of 30"):
        _tiny_run(cache, interrupt_at=7)
    resumed = _tiny_run(cache)
    assert resumed.log.steps == whole.log.steps and resumed.log.losses == whole.log.losses
    assert all(torch.equal(a, b) for a, b in zip(whole.model.state_dict().values(), resumed.model.state_dict().values()))


def _workers_running_for(proc, seconds):
    """A `ready()` that is true once `proc` has had two child processes (its pool) for `seconds`."""
    seen = []

    def ready():
        with open(f"/proc/{proc.pid}/task/{proc.pid}/children") as handle:
            if len(handle.read().split()) < 2:
                return False
        seen.append(time.time())
        return seen[-1] - seen[0] > seconds
    return ready


def test_ctrl_c_during_evaluate_is_one_line_from_the_whole_process_group(tmp_path):
    proc, chunks = _popen(tmp_path, "evaluate", "--env", "paint-block", "--planner", "oracle", "--tasks", "400",
                          "--workers", "2")
    stderr = _interrupt_when(proc, chunks, _workers_running_for(proc, seconds=2), group=True)
    assert proc.returncode == 128 + signal.SIGINT
    assert one_line(stderr) == "interrupted: nothing was written; rerun the command to evaluate"


def _progress_lock_kind(_) -> str:
    """Worker: the kinds of lock progress bars take here, auto and plain (tqdm's default makes a named semaphore)."""
    from tqdm.auto import tqdm as auto_tqdm
    from tqdm.std import tqdm as std_tqdm

    kinds = []
    for bar in (auto_tqdm, std_tqdm):
        list(bar(range(2), disable=True))
        kinds.append(type(getattr(bar.get_lock(), "mp_lock", bar.get_lock())).__module__)
    return " ".join(kinds)


def test_pool_workers_make_no_semaphore_an_interrupt_would_leak():
    """A terminated worker cannot unregister a named semaphore; the resource tracker then warns of a
    leak on the terminal, below the interrupt's one line (a CI run of the test above saw it)."""
    from hip_lite.core.parallel import parallel_map

    assert "multiprocessing" not in " ".join(parallel_map(_progress_lock_kind, [0, 1], workers=2))


def test_ctrl_c_during_reproduce_keeps_the_previous_notebook(tmp_path):
    out = tmp_path / "notebooks"
    out.mkdir()
    previous = out / "01_factorization.ipynb"
    previous.write_text("{}")   # stands for an earlier complete run
    proc, chunks = _popen(tmp_path, "reproduce", "--only", "01", "--out", str(out), "--force")
    stderr = _interrupt_when(proc, chunks, lambda: (out / ".01_factorization.partial.ipynb").exists(), group=True)
    assert proc.returncode == 128 + signal.SIGINT
    assert "notebook in progress was discarded" in one_line(stderr)
    assert previous.read_text() == "{}" and not list(out.glob("*.partial.ipynb"))


def test_reproduce_into_a_relative_folder_runs_where_the_kernel_runs(tmp_path, monkeypatch):
    """`--out notebooks` is relative to where the command started, not to notebooks/ where the kernel runs
    (and opens its log beside the executed copy)."""
    from hip_lite.report import notebook_runner
    targets = []
    monkeypatch.setattr(notebook_runner, "_execute_into", lambda papermill, notebook, target, parameters:
                        targets.append(target) or target.write_text("{}"))
    monkeypatch.chdir(tmp_path)
    notebook_runner.reproduce("ci", only=["01"], out="executed", force=True)
    assert targets == [tmp_path / "executed" / "01_factorization.ipynb"]


def test_reproduce_injects_only_parameters_that_differ_from_the_notebooks_defaults():
    """At ci (every notebook's default) the executed copy has no injected-parameters cell: it is the notebook
    as written, so the committed copies are."""
    from hip_lite.report.notebook_runner import NOTEBOOK_DIR, changed_parameters
    notebook = NOTEBOOK_DIR / "05_hip.ipynb"
    assert changed_parameters(notebook, {"scale": "ci"}) == {}
    assert changed_parameters(notebook, {"scale": "full", "env_name": "paint-block"}) == {"scale": "full"}
    assert changed_parameters(notebook, {"scale": "full", "env_name": "kitchen-tasks"}) == \
        {"scale": "full", "env_name": "kitchen-tasks"}


# --- 3. a damaged weights .json is named --------------------------------------------------------------
def test_truncated_weights_json_names_the_file_and_the_fix(tmp_path):
    meta = released_copy(tmp_path).with_suffix(".json")
    meta.write_text(meta.read_text()[:200])
    out = run_cli(tmp_path, *TRAIN_ID_FULL)
    assert out.returncode == 2
    line = one_line(out.stderr)
    assert str(meta) in line and "not valid JSON" in line and f"hip_lite/weights/{ID_WEIGHTS}.json over it" in line


# --- 4. --tasks has an upper bound --------------------------------------------------------------------
def test_evaluate_refuses_more_tasks_than_it_runs(tmp_path):
    out = run_cli(tmp_path, "evaluate", "--env", "paint-block", "--planner", "oracle", "--tasks", "1000000000",
                  timeout=60)
    assert out.returncode == 2 and "at most 10,000" in one_line(out.stderr)


# --- 5. killed writes' temp files and finished runs' checkpoints are cleaned -----------------------------
def test_stale_temp_files_are_removed_when_the_cache_opens(tmp_path):
    folder = tmp_path / "oracle_dataset"
    folder.mkdir()
    stale, fresh = folder / "abc.pkl.x1.tmp", folder / "abc.pkl.x2.tmp"
    stale.write_bytes(b"killed")
    fresh.write_bytes(b"in progress")
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    ArtifactCache(tmp_path)
    assert not stale.exists() and fresh.exists()


def test_a_finished_run_drops_its_checkpoint(tmp_path):
    cache = ArtifactCache(tmp_path)
    assert not _tiny_run(cache, minutes=0.0).done
    assert len(list((tmp_path / "tiny.checkpoint").glob("*.pkl"))) == 1
    assert _tiny_run(cache).done                       # resumes, finishes, drops the checkpoint
    assert not list((tmp_path / "tiny.checkpoint").glob("*")) and len(list((tmp_path / "tiny").glob("*.pkl"))) == 1
    cache.save("tiny.checkpoint", {"width": 4}, "tiny-1", {"left": "by an older run"})
    assert _tiny_run(cache).done and not list((tmp_path / "tiny.checkpoint").glob("*"))


def test_an_extendable_run_keeps_the_checkpoint_it_continues_from(tmp_path):
    assert _tiny_run(ArtifactCache(tmp_path), extendable=True).done
    assert len(list((tmp_path / "tiny.checkpoint").glob("*.pkl"))) == 1


# --- 6. demo --out is checked before the episode runs ---------------------------------------------------
@pytest.mark.parametrize("out, needle", [("{tmp}", "is a folder"), ("{tmp}/demo", "does not end in .gif"),
                                         ("{tmp}/file.txt/demo.gif", "which is a file, not a folder")])
def test_demo_checks_the_output_path_first(isolated_outputs, out, needle):
    tmp_path = isolated_outputs
    (tmp_path / "file.txt").write_text("")
    before = files_under(tmp_path)
    result = run_here("demo", "--env", "paint-block", "--planner", "oracle", "--out", out.format(tmp=tmp_path))
    assert result.returncode == 2 and needle in one_line(result.stderr)
    assert files_under(tmp_path) == before


# --- 7. bad values are refused -------------------------------------------------------------------------
@pytest.mark.parametrize("args, needle", [
    (["train", "language-model", "--env", "paint-block", "--minutes", "0"], "--minutes must be a positive"),
    (["train", "language-model", "--env", "paint-block", "--minutes", "-5"], "--minutes must be a positive"),
    (["train", "language-model", "--env", "paint-block", "--minutes", "nan"], "--minutes must be a positive"),
    (["train", "language-model", "--env", "paint-block", "--workers", "0"], "--workers must be at least 1"),
    (["train", "language-model", "--env", "paint-block", "--scale", "ci", "--release"], "--release writes full-scale"),
    (["demo", "--env", "paint-block", "--goal", ""], "--goal is empty"),
    (["demo", "--env", "paint-block", "--goal", "make tea"], "unknown word"),     # before HiP's models load
    (["reproduce", "--only", "99", "--out", "{tmp}/executed"], "no notebook matches"),
])
def test_bad_values_are_refused_before_anything_runs(isolated_outputs, args, needle):
    tmp_path = isolated_outputs
    result = run_here(*[a.format(tmp=tmp_path) for a in args])
    assert result.returncode == 2 and needle in one_line(result.stderr)
    assert files_under(tmp_path) == [] and not (tmp_path / "executed").exists()


# --- 8. messages name the file or folder they are about ------------------------------------------------
def test_a_broken_sidecar_is_named_in_the_warning(tmp_path):
    cache = ArtifactCache(tmp_path)
    path = cache.save("thing", {"a": 1}, "v1", [1, 2, 3])
    path.with_suffix(".json").write_text("{")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cache.load("thing", {"a": 1}, "v1") is None
    [warning] = caught
    assert f"cache entry {path.with_suffix('.json')} is unreadable" in str(warning.message)
    assert not path.exists()


def test_released_weights_message_names_their_folder(tmp_path):
    released_copy(tmp_path)
    out = run_cli(tmp_path, *TRAIN_ID_FULL)
    assert out.returncode == 0, out.stderr
    assert f"the released weights in {tmp_path / 'weights'} match this model" in out.stdout
    assert json.loads((tmp_path / "weights" / f"{ID_WEIGHTS}.json").read_text())["sha256"]
