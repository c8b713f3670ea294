"""Process-wide XLA settings lqtjax needs; imported first by ``lqtjax/__init__``."""

import os

# XLA:CPU (jax 0.10.2) intermittently deadlocked executing the solve (all threads idle, the
# result never ready; about half the runs of a short script) when its concurrency-optimised
# scheduler was on; off, 10 of 10 runs passed. The flag is read when the CPU backend starts,
# so it is set here, before any computation; LQTJAX_KEEP_XLA_FLAGS=1 leaves XLA_FLAGS alone.
#
# XLA:CPU's new fusion emitters (the default in jaxlib 0.10) spend a third of the compile of a
# solve for no gain here: with --xla_cpu_use_fusion_emitters=false the compile of one solve falls
# from 3.3-5.1 s to 2.1-4.0 s (2-core CPU, jaxlib 0.10.2) while the run takes the same time and
# gives the same bits (B = 1024, N = 4000, float32: 1.37 s against 1.40 s). jaxlib 0.11 no longer
# knows the flag (an unknown flag aborts the process), so it is set for jaxlib 0.10 only.
# XLA:CPU runs a while loop as one compiled kernel only when its carried state is below a byte
# threshold; above it each iteration is dispatched as thunks. A float64 discrete forward sweep
# at B = 1 (x, h, u: about 1.5 KB) was above the default and took 1.6-1.7 ms where the float32
# one took 0.3 ms; with the threshold at 4096 bytes it takes 0.13 ms, and solve_plan at B = 1,
# N = 4000 falls from 2.1-7.6 ms to 0.30 ms (experiments/bench_plan.py --breakdown, one process
# each, jaxlib 0.10.2). Larger loops (batches) are not affected, and the run of five test files
# (fuzz, schemes, laws, constrained, solve_grad) took the same CPU time (92-94 s) with and without
# it. Set for jaxlib 0.10, the version it was measured on.
# A flag the user's XLA_FLAGS already names (either value) is left as the user set it.


def _jaxlib_version() -> tuple[int, int]:
    """``(major, minor)`` of the installed jaxlib, without importing it; ``(0, 0)`` if unknown."""
    try:
        from importlib.metadata import version

        major, minor = version("jaxlib").split(".")[:2]
        return int(major), int(minor)
    except Exception:  # not installed as a distribution, or an odd version string
        return 0, 0


_FLAGS = ("--xla_cpu_enable_concurrency_optimized_scheduler=false",
          *(("--xla_cpu_use_fusion_emitters=false",
             "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=4096")
            if _jaxlib_version() == (0, 10) else ()))


def _add_flags(flags: str, wanted=_FLAGS) -> str:
    """``flags`` (an XLA_FLAGS string) with each of ``wanted`` appended unless it names it."""
    for flag in wanted:
        if flag.split("=")[0] not in flags:
            flags = (flags + " " + flag).strip()
    return flags


if not os.environ.get("LQTJAX_KEEP_XLA_FLAGS"):
    os.environ["XLA_FLAGS"] = _add_flags(os.environ.get("XLA_FLAGS", ""))

# The root of that deadlock (the flag above only makes it rarer): jaxlib 0.10.x's batched LAPACK
# kernels (lapack_*_ffi) split a batch worth more than about 2e5 flops into chunks on XLA's
# intra-op thread pool and wait for them (ParallelBatchMap -> BlockingCounter::Wait) inside the
# pool thread they run on. When XLA runs as many such kernels at once as the pool has threads
# (one per core: on 2 cores, the two independent batched solves of lqtjax.core.step_maps and
# the scheme's gains), no thread is left to run the chunks and the process hangs at 0 % CPU
# (`lqtjax tune` of a 3-joint arm, 4 runs of 4). With a one-thread pool the kernels run their
# batch inline (num_threads <= 1: one chunk), so it cannot happen. Upstream dropped the fan-out
# from open-source builds after jaxlib 0.11.0 (jax-ml/jax@859992407d, jax-ml/jax#36927).
# PJRT_NPROC sizes the pool when the CPU backend starts; a PJRT_NPROC or NPROC already set, or
# LQTJAX_KEEP_XLA_FLAGS=1, leaves it alone.
if not (os.environ.get("LQTJAX_KEEP_XLA_FLAGS") or "PJRT_NPROC" in os.environ
        or "NPROC" in os.environ):
    os.environ["PJRT_NPROC"] = "1"
