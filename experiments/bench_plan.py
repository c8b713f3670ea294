"""CPU benchmark of a prepared plan: ``lqt.solve`` in one call vs ``lqt.prepare`` once and
``lqt.solve_plan`` per reference.

Problem: the one of ``experiments/bench_solve.py`` (double integrator per axis, 2 DOF,
q = 1e4, p = 1, dt = 1e-3, N = 4000, random waypoint references, x0 at rest on r_0), float32,
``strategy="sequential"`` (and ``"blocked"`` at B = 1), B = 1 and B = 1024, for ``method``
continuous and discrete and ``outputs`` all or ``("u",)``.

For each row: the compile time of each call (first call less the median), and the run time
(median of ``--repeats`` after the first call) of ``lqt.solve``, of ``lqt.prepare`` and of
``lqt.solve_plan``; and whether ``solve_plan``'s solution is bitwise that of ``solve``.
``--unroll 1,2,4,8`` repeats the ``solve_plan`` timing with the per-reference scans of the
sequential strategy unrolled (``lqtjax.core.strategies.Sequential.unroll``), checking that the
solution does not change.

Usage::

    python experiments/bench_plan.py [--out results/bench_plan.json] [--quick]
        [--repeats 20] [--unroll 1,2,4,8] [--methods continuous,discrete]
        [--strategies sequential,blocked] [--batches 1,1024] [--breakdown]

``--quick``: N = 400, B = 1 and 16, 3 repeats (for testing).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # float32 runs pass float32 inputs explicitly
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from bench_solve import DT, machine_info, problem, run_times  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax.core import plan as plan_module  # noqa: E402
from lqtjax.core.adjoint import adjoint_pass, terminal_adjoint, terminal_step  # noqa: E402
from lqtjax.core.forward import forward_pass  # noqa: E402
from lqtjax.core.schemes import SCHEMES  # noqa: E402
from lqtjax.core.strategies import Sequential  # noqa: E402
from lqtjax.core.sweep import backward_sweep, forward_sweep  # noqa: E402
from lqtjax.files.atomic import save_json  # noqa: E402

METHODS = ("continuous", "discrete")
OUTPUTS = {"all": lqt.core.solution.OUTPUTS, "u": ("u",)}


def timed(fn, repeats):
    """``(compile_s, median_s, min_s, out)``: first call less the median, median, min."""
    first, runs, out = run_times(fn, repeats)
    med = statistics.median(runs)
    return max(first - med, 0.0), med, min(runs), out


def same(a, b) -> bool:
    return all((x is None and y is None) or np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(a, b, strict=True))


def bench_row(batch, method, outputs_name, n_steps, repeats, strategy="sequential"):
    system, weights, ref, x0 = problem(batch, 2, jnp.float32, n_steps)
    outputs = OUTPUTS[outputs_name]
    kw = dict(method=method, strategy=strategy)
    c_solve, t_solve, m_solve, want = timed(
        lambda: lqt.solve(system, weights, ref, DT, x0, outputs=outputs, **kw), repeats)
    c_prep, t_prep, m_prep, plan = timed(
        lambda: lqt.prepare(system, weights, DT, n_steps, **kw), repeats)
    c_plan, t_plan, m_plan, got = timed(
        lambda: lqt.solve_plan(plan, ref, x0, outputs=outputs), repeats)
    return {"batch": batch, "N": n_steps, "dof": 2, "dtype": "float32", "method": method,
            "strategy": strategy, "outputs": list(outputs), "outputs_name": outputs_name,
            "solve_compile_s": c_solve, "solve_s": t_solve, "solve_min_s": m_solve,
            "prepare_compile_s": c_prep, "prepare_s": t_prep, "prepare_min_s": m_prep,
            "plan_compile_s": c_plan, "plan_s": t_plan, "plan_min_s": m_plan,
            "plan_per_ref_us": 1e6 * t_plan / batch, "bitwise_equal": same(got, want),
            "repeats": repeats}, (plan, ref, x0, got)


def unroll_rows(case, factors, repeats):
    """``solve_plan`` of one row's plan with the sequential scans unrolled by each factor."""
    row, (plan, ref, x0, base) = case
    outputs = tuple(row["outputs"])
    out = []
    default = Sequential.unroll
    try:
        for k in factors:
            Sequential.unroll = k
            plan_module._solve_plan.clear_cache()
            c, t, m, got = timed(lambda: lqt.solve_plan(plan, ref, x0, outputs=outputs),
                                 repeats)
            out.append({"batch": row["batch"], "method": row["method"],
                        "outputs_name": row["outputs_name"], "unroll": k, "plan_compile_s": c,
                        "plan_s": t, "plan_min_s": m, "same_as_unroll_1": same(got, base)})
            print(f"  unroll {k:2d}: B={row['batch']:5d} {row['method']:10s} "
                  f"outputs={row['outputs_name']:3s} solve_plan {1e3 * t:8.3f} ms (min "
                  f"{1e3 * m:.3f}), compile {c:.2f} s, same {out[-1]['same_as_unroll_1']}",
                  flush=True)
    finally:
        Sequential.unroll = default
        plan_module._solve_plan.clear_cache()
    return out


def breakdown(method, n_steps, repeats, dtype=jnp.float32):
    """Where the time of one ``solve_plan`` goes at B = 1 (sequential, finite horizon): each
    part jitted on its own (the two sweeps of :mod:`lqtjax.core.sweep` that ``solve_plan``
    runs, and the stage-by-stage passes they replaced, arrays batch-last), a scan of
    ``n_steps`` trivial steps (the loop's own overhead), the compiled ``_solve_plan`` called
    without the entry checks, and ``solve_plan`` at N = 10 (the fixed cost of a call: checks,
    dispatch, the status read-back)."""
    system, weights, ref, x0 = problem(1, 2, dtype, n_steps)
    plan = lqt.prepare(system, weights, DT, n_steps, method=method, strategy="sequential")
    core, strat, scheme = plan.cores[0], Sequential(), SCHEMES[method]
    r, x0b = jnp.moveaxis(ref, 0, -1), x0.T

    def adjoint(core, r):
        h_N = terminal_adjoint(scheme, core.model, core.ric.R[0], r[-1], "finite")
        return adjoint_pass(strat, core.maps, r, h_N, terminal_step(core.model, r))

    def backward(core, ref):
        tail = jnp.moveaxis(ref[:, -2:], 0, -1)
        h_N = terminal_adjoint(scheme, core.model, core.ric.R[0], tail[-1], "finite")
        return backward_sweep(core.sweep[0], ref, h_N, terminal_step(core.model, tail),
                              public=False, chunk=1)

    def forward(core, ref, x0, h0, hs):
        return forward_sweep(scheme, core, core.sweep, ref, x0, h0, hs, {"u"}, chunk=1)

    h = jax.jit(adjoint)(core, r)
    h0, hs, _ = jax.jit(backward)(core, ref)
    x = jax.jit(lambda m, h, r, x0: forward_pass(strat, m, h, r, x0))(core.maps, h, r, x0b)
    parts = {
        "backward sweep": (jax.jit(backward), (core, ref)),
        "forward sweep (u)": (jax.jit(forward), (core, ref, x0b, h0, hs)),
        "staged: adjoint (17)": (jax.jit(adjoint), (core, r)),
        "staged: forward (19)": (jax.jit(lambda m, h, r, x0: forward_pass(strat, m, h, r, x0)),
                                 (core.maps, h, r, x0b)),
        "staged: control (13)": (jax.jit(scheme.control), (core.gains, x, h, r)),
        "trivial scan": (jax.jit(lambda v: jax.lax.scan(lambda c, a: (c + a, c), v[0], v)[1]),
                         (jnp.ones((n_steps, 4, 1), dtype),)),
    }
    small = problem(1, 2, dtype, 10)
    plan10 = lqt.prepare(small[0], small[1], DT, 10, method=method, strategy="sequential")
    out = {}
    for name, (fn, args) in parts.items():
        out[name] = timed(lambda fn=fn, args=args: fn(*args), repeats)[1:3]

    def compiled_only():
        with jax.default_matmul_precision("highest"):
            return plan_module._solve_plan(plan, ref, x0, outputs=("u",))

    out["_solve_plan u (no checks)"] = timed(compiled_only, repeats)[1:3]
    out["solve_plan u"] = timed(lambda: lqt.solve_plan(plan, ref, x0, outputs=("u",)),
                                repeats)[1:3]
    out["solve_plan u, N = 10"] = timed(
        lambda: lqt.solve_plan(plan10, small[2], small[3], outputs=("u",)), repeats)[1:3]
    name_dt = jnp.dtype(dtype).name
    for name, (med, low) in out.items():
        print(f"  breakdown {method:10s} {name_dt:7s} {name:26s} {1e3 * med:8.3f} ms (min "
              f"{1e3 * low:.3f})", flush=True)
    return {"method": method, "N": n_steps, "dtype": name_dt,
            **{name: {"median_s": med, "min_s": low} for name, (med, low) in out.items()}}


HEADER = (f"{'B':>5s} {'method':10s} {'strategy':10s} {'out':3s} {'solve ms':>9s} "
          f"{'prepare ms':>10s} {'plan ms':>9s} {'plan us/ref':>11s} {'c solve s':>9s} "
          f"{'c prep s':>8s} {'c plan s':>8s} {'bitwise':>7s}")


def format_row(r):
    return (f"{r['batch']:5d} {r['method']:10s} {r['strategy']:10s} {r['outputs_name']:3s} "
            f"{1e3 * r['solve_s']:9.3f} {1e3 * r['prepare_s']:10.3f} {1e3 * r['plan_s']:9.3f} "
            f"{r['plan_per_ref_us']:11.1f} {r['solve_compile_s']:9.2f} "
            f"{r['prepare_compile_s']:8.2f} {r['plan_compile_s']:8.2f} "
            f"{r['bitwise_equal']!s:>7s}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_plan.json")
    parser.add_argument("--quick", action="store_true", help="N = 400, B = 1 and 16, 3 repeats")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--unroll", default="", help="comma-separated unroll factors to try "
                        "on the B = 1 rows (e.g. 1,2,4,8); empty: none")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--strategies", default="sequential,blocked",
                        help="strategies of the B = 1 rows (B > 1: sequential only)")
    parser.add_argument("--batches", default=None, help="e.g. 1,1024 (default)")
    parser.add_argument("--breakdown", action="store_true",
                        help="also time the parts of one solve_plan at B = 1")
    parser.add_argument("--breakdown-dtypes", default="float32",
                        help="dtypes of the breakdown, e.g. float32,float64")
    parser.add_argument("--rows", action=argparse.BooleanOptionalAction, default=True,
                        help="the solve / prepare / solve_plan rows (--no-rows: breakdown only)")
    args = parser.parse_args(argv)
    n_steps = 400 if args.quick else 4000
    batches = (1, 16) if args.quick else (1, 1024)
    if args.batches:
        batches = tuple(int(b) for b in args.batches.split(","))
    repeats = args.repeats or (3 if args.quick else 20)
    factors = [int(k) for k in args.unroll.split(",") if k]
    print(machine_info(), flush=True)
    print(HEADER, flush=True)
    rows, unrolled = [], []
    for method in args.methods.split(",") if args.rows else ():
        for batch, strategy in [(b, s) for b in batches
                                for s in (args.strategies.split(",") if b == 1
                                          else ("sequential",))]:
            for outputs_name in (("all", "u") if batch == 1 else ("all",)):
                case = bench_row(batch, method, outputs_name, n_steps, repeats, strategy)
                rows.append(case[0])
                print(format_row(case[0]), flush=True)
                if factors and batch == 1 and strategy == "sequential":
                    unrolled += unroll_rows(case, factors, repeats)
    parts = ([breakdown(m, n_steps, repeats, jnp.dtype(d)) for m in args.methods.split(",")
              for d in args.breakdown_dtypes.split(",")] if args.breakdown else [])
    report = {"machine": machine_info(), "quick": args.quick,
              "problem": {"dt": DT, "N": n_steps, "dof": 2, "dtype": "float32",
                          "x0": "rest on r_0"},
              "rows": rows, "unroll": unrolled, "breakdown": parts}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_json(out, report)
    print(f"wrote {out}", flush=True)


if __name__ == "__main__":
    main()
