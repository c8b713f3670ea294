"""Strategy crossovers: sequential vs blocked vs parallel over batch size and horizon.

For every ``(B, N)`` of a grid, each strategy solves the benchmark problem of
``experiments/bench_solve.py`` (random waypoint paths, double integrator, q = 1e4, p = 1,
float32, u only) inside the caller's ``jax.jit``; the table gives the median run time after
compilation, the compile time, and the fastest strategy. ``lqtjax.core.solve.choose("auto")``
encodes the crossovers measured here (experiments/README.md, "bench_crossover.py").

Usage::

    python experiments/bench_crossover.py [--quick] [--out results/bench_crossover.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax
import jax.numpy as jnp
from bench_solve import DT, machine_info, problem, save_json, timed

import lqtjax as lqt

STRATEGIES = ("sequential", "blocked", "parallel")
FULL = {"batch": (1, 16, 256, 4096), "N": (400, 4000, 40_000)}
QUICK = {"batch": (1, 8), "N": (50, 200)}


def run(batch, n_steps, dof, strategy, method, repeats):
    system, weights, ref, x0 = problem(batch, dof, jnp.float32, n_steps)
    jitted = jax.jit(lambda s, w, r, x: lqt.solve(s, w, r, DT, x, method=method,
                                                  strategy=strategy, outputs=("u",)).u)
    first, median, _ = timed(lambda: jitted(system, weights, ref, x0), repeats)
    return {"batch": batch, "N": n_steps, "dof": dof, "method": method, "strategy": strategy,
            "compile_s": max(first - median, 0.0), "run_s": median}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_crossover.json")
    parser.add_argument("--quick", action="store_true", help="tiny grid, for a smoke test")
    parser.add_argument("--dof", type=int, default=2)
    parser.add_argument("--method", default="continuous", choices=("continuous", "discrete"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-elements", type=float, default=2e8,
                        help="skip grid points with B*N above this (memory)")
    args = parser.parse_args(argv)
    grid = QUICK if args.quick else FULL
    info = machine_info()
    print(info, flush=True)
    rows = []
    print(f"{'B':>6} {'N':>7} " + " ".join(f"{s:>20}" for s in STRATEGIES) + "  fastest")
    for n_steps in grid["N"]:
        for batch in grid["batch"]:
            if batch * n_steps > args.max_elements:
                continue
            cell = {s: run(batch, n_steps, args.dof, s, args.method, args.repeats)
                    for s in STRATEGIES}
            rows.extend(cell.values())
            best = min(cell, key=lambda s: cell[s]["run_s"])
            print(f"{batch:>6} {n_steps:>7} " + " ".join(
                f"{1e3 * cell[s]['run_s']:9.2f} ms ({cell[s]['compile_s']:4.1f} s)"
                for s in STRATEGIES) + f"  {best}", flush=True)
    report = {"machine": info, "method": args.method, "dof": args.dof, "dtype": "float32",
              "timing": "median run after compilation, jitted, u only; (compile s)",
              "rows": rows}
    out = save_json(Path(args.out), report)
    print(f"wrote {out}")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"{time.perf_counter() - t0:.0f} s")
