"""Why the fused (Pallas) strategy compiles for minutes, and what it costs when it does not.

Each configuration runs in its own subprocess under a timeout (a compile that hangs for
minutes costs that configuration only), and its row is appended to the JSON as soon as it ends
(``complete: false`` until the last). Per configuration: the time to trace and lower, to
compile (``jax.jit(...).lower(...).compile()``), the run time (median of repeats), the error
against the float64 sequential pass (``max |a - b| / max |b|``) and, for solves, the memory
floor of ``bench_solve.py`` measured in the same subprocess.

- ``passes``: ``Fused().backward`` and ``forward`` jitted together, float32, B references,
  ``N`` steps, state size ``n``, ``Phi`` constant (``(1, n, n)``: loaded once per program) or
  time-varying (``(N, n, n)``: ``n^2`` scalar loads per step), per ``chunk`` (time steps per
  loop iteration: the kernel body is unrolled ``chunk x n^2`` times).
- ``solve``: ``lqt.solve(strategy="fused")`` inside the caller's ``jax.jit``, continuous,
  finite horizon, all outputs (``bench_solve.bench_case``), per ``chunk``
  (``lqtjax.core.fused.DEFAULT_CHUNK`` set in the subprocess).

Usage (on a GPU; on a CPU the kernels are interpreted, use ``--quick``)::

    python experiments/fused_compile.py [--out results/fused_compile.json] [--quick]
        [--timeout 60] [--budget 540]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (B, N, n, phi, chunk), chunk 0: the default (lqtjax.core.fused.default_chunk)
FULL_PASSES = [
    (1024, 4000, 4, "varying", 0), (1024, 4000, 4, "varying", 8),
    (16384, 4000, 12, "varying", 0), (16384, 4000, 12, "constant", 0),
]
# (B, N, dof, chunk, strategy, horizon)
# (B, N, dof, chunk, strategy, horizon); "fused:R" runs Fused's Riccati pass by strategy R
FULL_SOLVES = [
    (16384, 4000, 6, 0, "fused:blocked", "finite"), (16384, 4000, 6, 0, "parallel", "finite"),
    (16384, 4000, 6, 0, "fused:parallel", "finite"), (1024, 4000, 2, 0, "fused:blocked", "finite"),
]
QUICK_PASSES = [(8, 50, 4, "constant", 1), (8, 50, 4, "varying", 2)]
QUICK_SOLVES = [(8, 50, 2, 1, "fused", "finite")]


def _say(*parts):  # progress on stderr: what a timed-out configuration got through
    print(f"[{time.strftime('%H:%M:%S')}]", *parts, file=sys.stderr, flush=True)


def _rel(a, b) -> float:
    import numpy as np
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def _compiled(fn, *args):
    import jax
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return compiled, t1 - t0, t2 - t1


def _runs(fn, repeats):
    import jax
    out = jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        out = None
        t = time.perf_counter()
        out = jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def worker_passes(B, N, n, phi, chunk, repeats):
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from lqtjax.core.fused import Fused
    from lqtjax.core.strategies import Sequential

    rng = np.random.default_rng(0)
    Qs, _ = np.linalg.qr(rng.standard_normal((N, n, n)))
    Phi = 0.999 * Qs if phi == "varying" else 0.999 * Qs[:1]
    c, s = 1e-2 * rng.standard_normal((N, n, B)), rng.standard_normal((n, B))
    f = Fused(chunk=chunk or None)
    both = lambda P, c, s: (f.backward(P, c, s), f.forward(P, c, s))  # noqa: E731
    args = [jnp.asarray(a, jnp.float32) for a in (Phi, c, s)]
    _say("passes: lowering and compiling")
    compiled, lower_s, compile_s = _compiled(both, *args)
    _say(f"passes: compiled in {compile_s:.1f} s (lowered in {lower_s:.1f} s)")
    run_s, out = _runs(lambda: compiled(*args), repeats)
    seq = Sequential()
    P64 = jnp.asarray(np.broadcast_to(Phi, (N, n, n)))
    ref = jax.jit(lambda P, c, s: (seq.backward(P, c, s), seq.forward(P, c, s)))(
        P64, jnp.asarray(c), jnp.asarray(s))
    floor = jax.jit(lambda c, s: (jnp.concatenate([2.0 * c + 1.0, s[None]]),
                                  jnp.concatenate([s[None], 3.0 * c - 1.0])))
    floor_s, _ = _runs(lambda: floor(args[1], args[2]), repeats)
    from lqtjax.core.fused import default_chunk
    return {"chunk_used": chunk or default_chunk(n, phi == "constant"),
            "lower_s": lower_s, "compile_s": compile_s, "run_s": run_s, "floor_s": floor_s,
            "ratio_to_floor": run_s / floor_s, "err_h": _rel(out[0], ref[0]),
            "err_x": _rel(out[1], ref[1])}


def worker_solve(B, N, dof, chunk, strategy, horizon, repeats):
    sys.path[:0] = [str(HERE), str(HERE.parent)]
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from bench_solve import DT, measure_floor, problem

    import lqtjax as lqt
    from lqtjax.core import fused

    if chunk:
        fused.default_chunk = lambda n, constant: chunk
    if strategy.startswith("fused:"):
        strategy, fused.DEFAULT_RICCATI = "fused", strategy.split(":")[1]
    system, weights, ref, x0 = problem(B, dof, jnp.float32, N)
    fn = lambda s, w, r, x: lqt.solve(s, w, r, DT, x, strategy=strategy,  # noqa: E731
                                      horizon=horizon)
    _say(f"solve {strategy} {horizon}: lowering and compiling")
    compiled, lower_s, compile_s = _compiled(fn, system, weights, ref, x0)
    _say(f"solve: compiled in {compile_s:.1f} s (lowered in {lower_s:.1f} s)")
    run_s, sol = _runs(lambda: compiled(system, weights, ref, x0), repeats)
    _say(f"solve: runs {run_s * 1e3:.2f} ms; the float64 sequential reference")
    k = min(B, 64)
    s64, w64, r64, x64 = problem(B, dof, jnp.float64, N)
    # blocked: it compiles in seconds on a GPU, where sequential took 86 s at 6 DOF
    base = lqt.solve(s64, w64, r64[:k], DT, x64[:k], strategy="blocked", horizon=horizon,
                     outputs=("x", "u"))
    row = {"lower_s": lower_s, "compile_s": compile_s, "run_s": run_s,
           "err_u": _rel(sol.u[:k], base.u), "err_x": _rel(sol.x[:k], base.x), "err_refs": k}
    del sol
    floor = measure_floor(ref, system.n_states, system.n_inputs, repeats)
    row.update(floor, ratio_to_floor=run_s / floor["floor_s"])
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/fused_compile.json"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per configuration")
    ap.add_argument("--budget", type=float, default=540.0, help="seconds for the whole run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:  # one configuration, its row as JSON on the last line of stdout
        kind, *cfg = json.loads(args.worker)
        row = (worker_passes if kind == "passes" else worker_solve)(*cfg, args.repeats)
        import jax
        row.update(device_kind=jax.devices()[0].device_kind, jax=jax.__version__)
        print(json.dumps(row))
        return
    start = time.perf_counter()
    passes, solves = (QUICK_PASSES, QUICK_SOLVES) if args.quick else (FULL_PASSES, FULL_SOLVES)
    jobs = [("passes", *c) for c in passes] + [("solve", *c) for c in solves]
    rows = []
    report = {"quick": args.quick, "timeout_s": args.timeout, "rows": rows, "complete": False}
    # no jax in this process: it would take the GPU's memory from the workers
    args.out.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(HERE.parent), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    for job in jobs:
        keys = (["part", "batch", "N", "n", "phi", "chunk"] if job[0] == "passes"
                else ["part", "batch", "N", "dof", "chunk", "strategy", "horizon"])
        row = dict(zip(keys, job, strict=True))
        left = args.budget - (time.perf_counter() - start)
        if left < 20:
            row["skipped"] = "out of budget"
        else:
            t = time.perf_counter()
            try:
                done = subprocess.run(
                    [sys.executable, __file__, "--repeats", str(args.repeats), "--worker",
                     json.dumps(job)], capture_output=True, text=True, env=env,
                    timeout=min(args.timeout, left))
                if done.returncode == 0:
                    row.update(json.loads(done.stdout.strip().splitlines()[-1]))
                    report.setdefault("device_kind", row.get("device_kind"))
                else:
                    row["error"] = (done.stderr or done.stdout)[-1500:]
            except subprocess.TimeoutExpired as err:
                row["timeout"] = f"did not finish in {min(args.timeout, left):.0f} s"
                tail = err.stderr.decode() if isinstance(err.stderr, bytes) else err.stderr
                row["progress"] = (tail or "")[-600:]
            row["wall_s"] = time.perf_counter() - t
        rows.append(row)
        print(json.dumps(row)[:600], flush=True)
        args.out.write_text(json.dumps(report, indent=1))
    report["complete"] = True
    report["wall_s"] = time.perf_counter() - start
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out} in {report['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
