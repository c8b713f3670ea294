"""Standalone (no lqtjax) repro of the XLA:CPU deadlock of jaxlib 0.10.x's batched LAPACK kernels.

``WIDTH`` (default 3) independent batched triangular solves in one jit. Each one's work
(batch * m * n * m = 1150 * 3 * 36 * 3 > 2e5 flops) is over jaxlib's threshold, so its kernel
(``lapack_strsm_ffi``) splits the batch into chunks, schedules them on XLA's intra-op pool and
blocks in ``ParallelBatchMap -> absl::BlockingCounter::Wait`` inside the pool thread it runs
on. XLA's thunk executor runs the independent solves at once on the pool's threads (one per
core); once every pool thread is such a waiter, nothing runs the chunks: a hang at 0 % CPU.

On the 2-core machine, jax 0.10.2: hangs in the first iteration 3 of 3 runs with the default
XLA_FLAGS; with lqtjax's --xla_cpu_enable_concurrency_optimized_scheduler=false only sometimes
(WIDTH=8: 1 of 2); never with PJRT_NPROC=1 (a one-thread pool: the kernels run inline).

    timeout -s KILL 60 python experiments/trsm_deadlock.py [iterations]   # killed: it hung
"""
import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")
import jax
import jax.numpy as jnp
from jax import lax

B, M, N = 1150, 3, 36  # the shapes of the tune_arm3 step (lqtjax maps.step_maps / schemes.gains)


WIDTH = int(os.environ.get("WIDTH", "3"))  # independent solves in the program


@jax.jit
def solves(a, b, c, d):
    outs = [lax.linalg.triangular_solve(a + i * c, jnp.sin(b + i * d), left_side=True, lower=True)
            for i in range(WIDTH)]
    return sum(o[0, 0, 0] for o in outs)


def main(iterations: int) -> int:
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    tri = lambda key: jnp.tril(jax.random.normal(key, (B, M, M))) + 4 * jnp.eye(M)  # noqa: E731
    a, c = tri(k[0]), tri(k[1])
    b, d = jax.random.normal(k[2], (B, M, N)), jax.random.normal(k[3], (B, M, N))
    print(f"jax {jax.__version__}, {os.cpu_count()} CPUs, WIDTH={WIDTH}, "
          f"XLA_FLAGS={os.environ.get('XLA_FLAGS')!r}, PJRT_NPROC={os.environ.get('PJRT_NPROC')}",
          flush=True)
    start = time.perf_counter()
    for i in range(iterations):
        float(solves(a, b, c, d))  # waits for the result (where the hang shows)
        if i % 100 == 0:
            print(f"iteration {i}  {time.perf_counter() - start:.2f} s", flush=True)
    print(f"ok: {iterations} iterations in {time.perf_counter() - start:.2f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000))
