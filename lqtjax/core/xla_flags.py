"""Process-wide XLA settings lqtjax needs; imported first by ``lqtjax/__init__``."""

import os

# XLA:CPU (jax 0.10.2) intermittently deadlocked executing the solve (all threads idle, the
# result never ready; about half the runs of a short script) when its concurrency-optimised
# scheduler was on; off, 10 of 10 runs passed. The flag is read when the CPU backend starts,
# so it is set here, before any computation; LQTJAX_KEEP_XLA_FLAGS=1 leaves XLA_FLAGS alone.
_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if not os.environ.get("LQTJAX_KEEP_XLA_FLAGS") and _FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()
