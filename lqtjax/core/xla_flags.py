"""Process-wide XLA settings lqtjax needs; imported first by ``lqtjax/__init__``."""

import os

# XLA:CPU (jax 0.10.2) intermittently deadlocked executing the solve (all threads idle, the
# result never ready; about half the runs of a short script) when its concurrency-optimised
# scheduler was on; off, 10 of 10 runs passed. The flag is read when the CPU backend starts,
# so it is set here, before any computation; LQTJAX_KEEP_XLA_FLAGS=1 leaves XLA_FLAGS alone.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if not os.environ.get("LQTJAX_KEEP_XLA_FLAGS") and _FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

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
