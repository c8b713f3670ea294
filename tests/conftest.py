"""Tests run in float64 (float32 is checked explicitly where it matters)."""

import os
import sys
from pathlib import Path

# NumPy's BLAS on one thread (unless the caller set it): the dense-QP and SciPy oracles are
# small matrices, and on the 2-core machine each xdist worker's OpenBLAS would otherwise start
# a thread per core beside the other worker and XLA; one dense-QP check of the limit fuzz took
# 4.9 s with the default threads and 0.37 s with one. Read when NumPy loads: set here, before
# anything below imports it (the test subprocesses inherit it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# lqtjax/core/xla_flags.py sets lqtjax's XLA flags when lqtjax is imported (before any
# computation; also in the CLI subprocesses and notebook kernels, which inherit XLA_FLAGS). The
# tests add XLA's backend optimisation level 0 (LQTJAX_TEST_OPT=1..3 sets another, "keep" leaves
# XLA's default): with it XLA:CPU compiles a solve another 2-3x faster, and the suite's runs are
# short (tests/core/test_schemes.py, cold: 52 s -> 37 s with both).
_OPT = os.environ.get("LQTJAX_TEST_OPT", "0")
if _OPT != "keep" and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + f" --xla_backend_optimization_level={_OPT}").strip()

# see lqtjax/core/xla_flags.py: a one-thread intra-op pool, so that jaxlib's batched LAPACK
# kernels cannot deadlock (set here too, in case anything starts the backend before lqtjax)
os.environ.setdefault("PJRT_NPROC", "1")

# JAX's persistent compilation cache under the virtual environment (.venv/jax-cache), shared by
# the xdist workers and inherited by the subprocesses (CLI runs, notebook kernels): a second
# `make test` in the same checkout skips most of XLA's compiles (about 70 % of the suite's
# time), and within one run the subprocesses reuse what the workers compiled. Entries are keyed
# by the computation, the jax/jaxlib version and the flags, so a stale one is never used.
# LQTJAX_TEST_CACHE=0 turns it off; a JAX_COMPILATION_CACHE_DIR already set is kept.
if (os.environ.get("LQTJAX_TEST_CACHE", "1") != "0" and sys.prefix != sys.base_prefix
        and "JAX_COMPILATION_CACHE_DIR" not in os.environ):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(Path(sys.prefix) / "jax-cache")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

# hypothesis profiles for tests/test_fuzz.py: LQTJAX_FUZZ=fast (default) | medium | long
try:
    import os

    from hypothesis import HealthCheck, Phase, settings

    _common = dict(derandomize=True, database=None, deadline=None, print_blob=True,
                   suppress_health_check=list(HealthCheck))
    settings.register_profile("fast", **_common)
    settings.register_profile("medium", **_common)
    settings.register_profile("long", phases=[Phase.explicit, Phase.generate], **_common)
    settings.load_profile(os.environ.get("LQTJAX_FUZZ", "fast"))
except ImportError:  # hypothesis is only needed by the fuzz suite
    pass


# Every compiled XLA executable keeps its code mapped. An xdist worker that runs half the suite
# compiles thousands of them and can reach the kernel's vm.max_map_count (65530): LLVM then
# fails to map new code and the worker died with a segfault inside backend_compile (CI,
# test_solve_grad after ~20 files; four files alone reached 28,800 maps). Between modules,
# drop jax's caches once a process holds more than half the limit.
_MAP_LIMIT = 32_768


def _mapped_regions() -> int:
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


def pytest_runtest_teardown(item, nextitem):
    if nextitem is not None and nextitem.module is item.module:
        return
    if _mapped_regions() > _MAP_LIMIT:
        import gc

        jax.clear_caches()
        gc.collect()


# Seconds per file of a cold default run on 2 cores (the --junitxml of 2026-12-21, rounded),
# for the order below only: pytest-xdist's --dist loadfile hands out whole files in collection
# order, and the collection order is alphabetical, which put the largest file (tuning) last; one
# worker then ran it alone at the end. Largest first (longest-processing-time scheduling) ends
# both workers at about the same time. A file not listed counts as small; a stale figure only
# costs balance, never a result.
_FILE_SECONDS = {
    "core/test_strategies.py": 70, "core/test_fuzz.py": 96, "tuning/test_tuning.py": 90,
    "cli/test_cli.py": 86, "core/test_are_robust.py": 61, "core/test_plan.py": 60,
    "mjx/test_mjx_plants.py": 43, "laws/test_laws.py": 42, "constrained/test_convergence.py": 36,
    "mjx/test_mjx_lqt.py": 36, "paper/test_paper_claims.py": 35, "mjx/test_torque_limits.py": 27,
    "core/test_decouple.py": 25, "cli/test_rest.py": 22, "core/test_solve_grad.py": 20,
    "cli/test_time_scale.py": 20, "mjx/test_mjx_ilqt.py": 20,
    "mjx/test_mjx_ilqt_hydraulic.py": 20, "core/test_ilqt.py": 20,
    "constrained/test_lanes.py": 34, "constrained/test_decouple_limits.py": 28,
}


def _file_seconds(item) -> int:
    path = str(item.path).replace(os.sep, "/")
    return next((v for k, v in _FILE_SECONDS.items() if path.endswith("tests/" + k)), 0)


def pytest_collection_modifyitems(config, items):
    """The largest files first (see ``_FILE_SECONDS``); ``@pytest.mark.long`` tests run only
    with LQTJAX_LONG=1 (make test-long)."""
    items.sort(key=lambda item: -_file_seconds(item))  # stable: a file keeps its own order
    if os.environ.get("LQTJAX_LONG") == "1":
        return
    import pytest

    skip = pytest.mark.skip(reason="long profile: LQTJAX_LONG=1 (make test-long)")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
