import pytest

from hip_lite.envs import get_domain


@pytest.fixture(scope="session")
def paint_block():
    return get_domain("paint-block")


@pytest.fixture()
def paint_env(paint_block):
    env = paint_block.make_env()
    yield env
    env.close()


@pytest.fixture()
def isolated_outputs(tmp_path, monkeypatch):
    """Cache, runs and weights folders inside tmp_path, so tests never touch the repository's."""
    for var, sub in (("HIP_LITE_CACHE", "cache"), ("HIP_LITE_RUNS", "runs"), ("HIP_LITE_WEIGHTS", "weights")):
        monkeypatch.setenv(var, str(tmp_path / sub))
    return tmp_path
