"""Session-wide test settings."""

import os
from pathlib import Path

import jax
import pytest

import qran_jax  # noqa: F401 (its XLA:CPU instruction-set cap must precede any JAX computation)
from qran_jax import cli
from qran_jax.run import compile_cache
from qran_jax.viz import replay

QUICK = str(Path(__file__).resolve().parents[1] / "configs" / "quickstart.toml")
# The run that test_replay.py and test_render.py replay and draw. Camera sensing (the camera
# panel needs images, the replay the seed's noise key), 2 seeds, 2 short episodes, one seed's
# trajectories (and nets) saved, a small net. Q-RAN alone: the linear controller is rendered from
# a config. The renders of the run that retrain use --batch run: the run's shapes, so a test
# module compiles the training once.
TINY_RENDER = ["--seeds", "2", "--set", "experiment.train_episodes=2", "--set",
               "experiment.eval_poses=2", "--set", "env.t_max=60", "--set", "ran.capacity=32",
               "--set", "experiment.trajectory_seeds=1", "--set", "experiment.chunk_steps=200",
               "--set", 'experiment.controllers=["qran"]', "--quiet"]


@pytest.fixture(autouse=True, scope="session")
def _compile_cache_in_tmp(tmp_path_factory):
    """Every test caches its compiled programs in one temporary directory, new for each session
    and shared by the pytest-xdist workers (their base directories are siblings), so a program
    that several tests compile alike compiles once. `qran run` and `qran reproduce` take it
    too: their default cache would be the user's ~/.cache."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    path = root / "jax-cache"
    path.mkdir(exist_ok=True)
    mp = pytest.MonkeyPatch()
    mp.setenv("QRAN_COMPILE_CACHE", str(path))
    # Every program, however quick to compile: the small ones (one eager jnp op each, a few
    # thousand in the suite, about 40 ms apiece) are then compiled once for both workers and
    # the tests' subprocesses, not once in each.
    mp.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # One CPU device per test process (the xdist workers share the cores already), whichever
    # test first calls `qran` in it; tests that need several devices ask for them themselves.
    mp.setenv("QRAN_CPU_DEVICES", "1")
    compile_cache.enable(path)
    yield
    mp.undo()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    """A fresh ``TINY_RENDER`` run directory for each test module that asks for it."""
    out = tmp_path_factory.mktemp("tiny") / "tiny"
    assert cli.main(["run", QUICK, *TINY_RENDER, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def episode(tiny_run) -> replay.Episode:
    """Q-RAN's episode of seed 0 from pose 0 of ``tiny_run``, replayed in the run's batch."""
    source = replay.load_source(tiny_run)
    return replay.replay(source, replay.choose(source, "qran", 0, 0), batch="run")
