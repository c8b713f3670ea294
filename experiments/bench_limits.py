"""Speed of the hard limits: ``solve_constrained`` and ``time_scale`` per path, beside the
unconstrained solve of the same problem (the baseline ratio), in one run.

Case (issue 19): 6 axes, triple integrator (u = jerk), N = 500, dt = 0.01, random 5-waypoint
paths at path speed ``--speed`` x vmax (vmax 0.8, amax 3, jmax 20), Q = 1e4, P = 1,
``method="discrete"``. Rows: B = 1 and B = ``--batch`` (default 1024), float64 and float32;
for each: the compile time (first call less the median), the median run time per call and per
path, ADMM iterations (median, max), max_iter stops, and the ratio to ``lqt.solve`` (discrete,
sequential) of the same references. The solve rows run coupled (``decouple=False``) and per
axis (``decouple="auto"``, :mod:`lqtjax.constrained.axes`) in the same run (``--decouple``),
``x cpl`` the speed-up of the per-axis solve over the coupled one (``--batches 1,8,64``).
``time_scale`` at B = 1 and at ``--ts-batch`` paths.
Prints a table and writes JSON (partial rows as it goes). Runs on whatever device JAX picks
(``JAX_PLATFORMS=cpu`` for the CPU).

    python experiments/bench_limits.py --out results/bench_limits.json [--batch 1024]
        [--repeats 3] [--quick] [--batches 1,8,64] [--decouple both|auto|off] [--no-time-scale]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from bench_solve import run_times  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax import constrained as C  # noqa: E402
from lqtjax.paths.references import random_waypoint_paths  # noqa: E402

VMAX, AMAX, JMAX, DT, AXES = 0.8, 3.0, 20.0, 0.01, 6


def _timed(fn, repeats):
    first, runs, out = run_times(fn, repeats)
    med = statistics.median(runs)
    return out, med, max(first - med, 0.0)


def case(B, N, dtype, speed, repeats, what, decouple="auto"):
    system = lqt.systems.triple_integrator(AXES, dtype=dtype)
    limits = C.derivative_limits(system, vmax=VMAX, amax=AMAX, jmax=JMAX)
    r = random_waypoint_paths(jax.random.PRNGKey(B + N), B, 5, AXES, DT, N, speed=speed * VMAX,
                              extent=1.0, dtype=dtype)
    W = lqt.Weights(Q=1e4, P=1.0)
    x0 = jnp.zeros((B, system.n_states), dtype).at[:, :AXES].set(r[:, 0])
    base = jax.jit(lambda r, x0: lqt.solve(system, W, r, DT, x0=x0, method="discrete",
                                           strategy="sequential").u)
    _, t_base, c_base = _timed(lambda: base(r, x0), repeats)
    if what == "solve":
        fn = lambda: C.solve_constrained(system, W, r, DT, limits, x0,  # noqa: E731
                                         decouple=decouple)
    else:
        fn = lambda: C.time_scale(system, W, r, DT, limits, x0)  # noqa: E731
    sol, t, comp = _timed(fn, repeats)
    it = np.asarray(sol.iterations)
    return {
        "what": what, "decouple": decouple if what == "solve" else None, "B": B, "N": N,
        "dtype": jnp.dtype(dtype).name, "axes": AXES,
        "speed_x_vmax": speed, "device": jax.devices()[0].device_kind,
        "compile_s": comp, "run_s": t, "per_path_ms": 1e3 * t / B,
        "unconstrained_per_path_ms": 1e3 * t_base / B, "unconstrained_compile_s": c_base,
        "ratio_to_unconstrained": t / t_base,
        "median_iterations": float(np.median(it)), "max_iterations": int(it.max()),
        "max_iter_stops": int(np.sum(np.asarray(sol.status) == C.MAX_ITER)),
        "feasible": int(np.sum(np.asarray(sol.feasible))),
        "max_violation": float(np.max(np.asarray(sol.violation))),
        "median_scale": float(np.median(np.asarray(sol.scale))),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/bench_limits.json"))
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--ts-batch", type=int, default=64)
    ap.add_argument("--N", type=int, default=500)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dtypes", default="float64,float32")
    ap.add_argument("--quick", action="store_true", help="N = 100, B = 1 and 8, 1 repeat")
    ap.add_argument("--batches", default=None,
                    help="comma-separated batch sizes of the solve rows (overrides --batch)")
    ap.add_argument("--decouple", choices=("both", "auto", "off"), default="both",
                    help="solve rows per axis (auto), coupled (off) or both, with the ratio "
                         "coupled / decoupled (default both)")
    ap.add_argument("--no-time-scale", action="store_true", help="skip the time_scale rows")
    a = ap.parse_args(argv)
    N, Bs, ts_Bs, rep = a.N, (1, a.batch), (1, a.ts_batch), a.repeats
    if a.quick:
        N, Bs, ts_Bs, rep = 100, (1, 8), (1, 4), 1
    if a.batches:
        Bs = tuple(int(b) for b in a.batches.split(","))
    ways = {"both": (False, "auto"), "auto": ("auto",), "off": (False,)}[a.decouple]
    rows = []
    a.out.parent.mkdir(parents=True, exist_ok=True)
    head = (f"{'what':11}{'decouple':>9}{'B':>6}{'dtype':>9}{'ms/path':>10}{'x unc':>8}"
            f"{'x cpl':>7}{'compile':>9}{'it med':>8}{'it max':>8}{'stops':>6}{'feas':>6}")
    print(head)
    for dt_name in a.dtypes.split(","):
        dtype = jnp.dtype(dt_name)
        todo = [("solve", B, w) for B in Bs for w in ways]
        todo += [] if a.no_time_scale else [("time_scale", B, False) for B in ts_Bs]
        coupled = {}
        for what, B, way in todo:
            row = case(B, N, dtype, a.speed, rep, what, way)
            if what == "solve" and way is False:
                coupled[B] = row["run_s"]
            row["speedup_vs_coupled"] = (coupled[B] / row["run_s"]
                                         if what == "solve" and B in coupled else None)
            rows.append(row)
            sp = row["speedup_vs_coupled"]
            print(f"{what:11}{row['decouple']!s:>9}{B:>6}{dt_name:>9}"
                  f"{row['per_path_ms']:>10.2f}{row['ratio_to_unconstrained']:>8.1f}"
                  f"{'' if sp is None else f'{sp:.1f}':>7}{row['compile_s']:>9.1f}"
                  f"{row['median_iterations']:>8.0f}{row['max_iterations']:>8}"
                  f"{row['max_iter_stops']:>6}{row['feasible']:>6}", flush=True)
            a.out.write_text(json.dumps({
                "machine": platform.platform(), "jax": jax.__version__,
                "settings": C.DEFAULT_SETTINGS._asdict(), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
