"""Benchmark of ``lqt.solve``: batch 1/64/1024, N = 4000, dof 2 and 6, float32/64, both methods.

Prints a table and writes JSON: compile time, run time, time per reference, and the time per
reference of a plain SciPy ``solve_ivp`` solve of the same problem (measured in the same run on a
few references) as the baseline ratio. Usage::

    python experiments/bench_solve.py [--out results/bench_solve.json] [--quick]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # float32 runs pass float32 inputs explicitly
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import scipy_lqt  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax.cli import save_json  # noqa: E402

DT, N, Q, P = 1e-3, 4000, 1e4, 1.0


def references(batch, dof, dtype, seed=0):
    key = jax.random.PRNGKey(seed)
    r = lqt.references.random_waypoint_paths(key, batch, 6, dof, DT, N, speed=1.0, extent=0.5)
    return r.astype(dtype)


def time_solve(batch, dof, dtype, method, repeats):
    system = lqt.systems.double_integrator(dof, dtype=dtype)
    weights = lqt.Weights(Q=jnp.asarray(Q, dtype), P=jnp.asarray(P, dtype))
    ref = references(batch, dof, dtype)
    x0 = lqt.rest_state(system, ref[:, 0])
    start = time.perf_counter()
    jax.block_until_ready(lqt.solve(system, weights, ref, DT, x0, method=method))
    first = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        sol = jax.block_until_ready(lqt.solve(system, weights, ref, DT, x0, method=method))
        runs.append(time.perf_counter() - start)
    run = statistics.median(runs)
    return {"compile_s": max(first - run, 0.0), "run_s": run, "per_ref_us": 1e6 * run / batch,
            "sol": sol, "ref": ref, "x0": x0}


def scipy_baseline(dof, n_refs):
    system = lqt.systems.double_integrator(dof, dtype=jnp.float64)
    ref = np.asarray(references(n_refs, dof, jnp.float64))
    x0 = np.asarray(lqt.rest_state(system, ref[:, 0]))
    Qm, Pm, Sm = Q * np.eye(dof), P * np.eye(dof), np.zeros((dof, dof))
    start = time.perf_counter()
    us = [scipy_lqt.solve_one(*system, Qm, Pm, Sm, ref[i], DT, x0[i])[2] for i in range(n_refs)]
    per_ref = (time.perf_counter() - start) / n_refs
    return per_ref, ref, x0, np.stack(us)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_solve.json")
    parser.add_argument("--quick", action="store_true", help="batch 1 and 64 only, 2 repeats")
    parser.add_argument("--scipy-refs", type=int, default=2)
    args = parser.parse_args(argv)
    batches = (1, 64) if args.quick else (1, 64, 1024)
    repeats = 2 if args.quick else 5
    rows, accuracy = [], {}
    baseline = {}
    for dof in (2, 6):
        per_ref, ref, x0, u_ref = scipy_baseline(dof, args.scipy_refs)
        baseline[dof] = per_ref
        system = lqt.systems.double_integrator(dof, dtype=jnp.float64)
        sol = lqt.solve(system, lqt.Weights(Q, P), jnp.asarray(ref), DT, jnp.asarray(x0))
        accuracy[dof] = float(np.abs(np.asarray(sol.u) - u_ref).max() / np.abs(u_ref).max())
        for dtype in (jnp.float32, jnp.float64):
            for method in ("continuous", "discrete"):
                for batch in batches:
                    res = time_solve(batch, dof, dtype, method, repeats)
                    rows.append({
                        "batch": batch, "N": N, "dof": dof, "dtype": jnp.dtype(dtype).name,
                        "method": method, "compile_s": res["compile_s"], "run_s": res["run_s"],
                        "per_ref_us": res["per_ref_us"],
                        "speedup_vs_scipy": per_ref * 1e6 / res["per_ref_us"],
                    })
                    r = rows[-1]
                    print(f"B={batch:5d} dof={dof} {r['dtype']:8s} {method:10s} "
                          f"compile {r['compile_s']:6.2f} s  run {1e3 * r['run_s']:9.2f} ms  "
                          f"{r['per_ref_us']:10.1f} us/ref  x{r['speedup_vs_scipy']:9.0f} vs "
                          "scipy", flush=True)
    report = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "device": str(jax.devices()[0]), "jax": jax.__version__},
        "dt": DT, "N": N, "q": Q, "p": P,
        "scipy_solve_ivp_per_ref_s": {str(k): v for k, v in baseline.items()},
        "scipy_rel_u_difference_float64_continuous": {str(k): v for k, v in accuracy.items()},
        "rows": rows,
    }
    out = save_json(Path(args.out), report)
    print(f"scipy solve_ivp: {baseline} s per reference; relative u difference {accuracy}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
