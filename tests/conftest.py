"""Shared fixtures: the project's own test data and the optional ../shared data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (CI must not depend on luck);
# HYPOTHESIS_PROFILE=explore draws new ones when hunting for failures.
settings.register_profile("repeatable", derandomize=True, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

_XLA_CACHE = None  # the run's own compilation cache folder, removed at the end


def pytest_configure(config):
    """One persistent XLA compilation cache for the whole run, in a fresh temporary
    folder (so no run depends on an earlier one), shared through the environment with
    the processes the run starts: pytest-xdist's workers (``make check`` runs two) and
    notebook kernels.

    The suite compiles the same programs again and again: the autouse fixture below
    drops the in-memory caches after every module, each worker compiles what the other
    already compiled, and notebooks and experiments compile the detector and tracker
    their own modules already compiled. Compiling dominates their time on CPU:
    tests/test_experiments.py::test_tracker_speed_small took 156 s with an empty cache
    and 53 s with a warm one on 2 CPU cores. A cache hit skips only XLA's compilation;
    tracing still runs, so the compiles-once (trace-count) tests see every trace. A folder already named in
    JAX_COMPILATION_CACHE_DIR is used as it is; JAX_COMPILATION_CACHE_DIR= (empty)
    turns the cache off."""
    global _XLA_CACHE
    import tempfile

    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        _XLA_CACHE = tempfile.mkdtemp(prefix="broccoli-jax-tests-xla-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = _XLA_CACHE
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
    # The tests compile far more than they compute (small frames, few repeats), and
    # XLA's CPU backend spends much of a compile in LLVM's optimiser, so the tests
    # compile at LLVM's level 1 without its expensive passes (vectorisation, unrolling);
    # docs/performance.md has the timings. Not level 0: there a batch-norm CNN's
    # training loss turned NaN (tests/cnn/test_train.py), so level 0 does not compute
    # what users run. Benchmarks and users keep XLA's defaults; an XLA_FLAGS that names
    # either setting keeps it.
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        flags = f"{flags} --xla_backend_optimization_level=1".strip()
    if "xla_llvm_disable_expensive_passes" not in flags:
        flags = f"{flags} --xla_llvm_disable_expensive_passes=true"
    os.environ["XLA_FLAGS"] = flags
    import jax

    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"] or None)
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


def pytest_unconfigure(config):
    if _XLA_CACHE is not None:
        import shutil

        shutil.rmtree(_XLA_CACHE, ignore_errors=True)


ROOT = Path(__file__).resolve().parents[1]
TEST_DATA = ROOT / "tests" / "data"
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def test_data() -> Path:
    return TEST_DATA


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (real Kinect frames and PCL outputs); absent on a user's clone."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"{SHARED_DATA} is absent (only the project's machines have ../shared)")
    return SHARED_DATA


def _release():
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


def _map_count() -> int:
    """Memory maps this process holds (0 where /proc is absent)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def _map_limit() -> int:
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return 65530


_MAP_BUDGET = _map_limit() // 2


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drops JAX's compiled programs after each test module. Every compiled executable
    holds a few memory maps; the whole suite compiles thousands of programs, and one
    process past the kernel's vm.max_map_count (65530) segfaults inside XLA's compiler
    (measured: 14,858 maps after tests/track + tests/segment alone)."""
    yield
    _release()


@pytest.fixture(autouse=True)
def _release_when_maps_run_short():
    """Drops them after any test that leaves the process holding more than half of
    vm.max_map_count maps. One module can run out on its own:
    tests/test_experiments.py reached 64,280 maps at its 23rd test (every experiment
    compiles its own detector, tracker and CNN) and the process aborted in JAX's
    compilation-cache write (``put_executable_and_time``) of test_motion3d_small,
    which passes alone. A program dropped here that took over 0.1 s to compile is
    loaded again from the run's persistent cache, not recompiled."""
    yield
    if _map_count() > _MAP_BUDGET:
        _release()
