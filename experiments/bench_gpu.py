"""GPU benchmark of ``lqt.solve``: every GPU case in one run, with the memory floor of each.

Cases (float32, dt = 1e-3, q = 1e4, p = 1, double integrator per axis, random waypoint
references, x0 at rest on r_0; each for every strategy of ``bench_solve.STRATEGIES``
(sequential, blocked, parallel, and fused on a GPU), ``method`` continuous unless ``--methods``
says otherwise):

- B = 1, N = 4000, 2 DOF;  B = 1, N = 100000, 2 DOF;
- B = 16384, N = 4000, 6 DOF, direct and inside the caller's ``jax.jit``;
- B = 1024, N = 4000, 2 DOF.

Also: the float32-vs-float64 accuracy at B = 1, N = 4000 (``max |u - u_ref| / max |u_ref|``
against sequential float64), and the reverse-mode memory at N = 100000 (``jax.grad`` of the
summed cost w.r.t. Q; XLA's ``memory_analysis()`` of the compiled gradient and of the compiled
forward cost, and the gradient's time). The floor (``bench_solve.py``) is measured in the same
run for every case. Writes ``results/bench_gpu.json`` (with ``jax.devices()[0].device_kind``)
and prints the table. No peers, no internet needed: jax, numpy and this checkout only.

Usage::

    python experiments/bench_gpu.py [--out results/bench_gpu.json] [--quick] [--repeats 5]

``--quick``: tiny sizes (for a test on CPU).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]  # this checkout's lqtjax, installed or not

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float32 runs pass float32 inputs explicitly
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_solve import (  # noqa: E402
    DT,
    HEADER,
    STRATEGIES,
    bench_case,
    format_row,
    machine_info,
    problem,
    save_json,
    timed,
)

import lqtjax as lqt  # noqa: E402

FULL = {"B1": (1, 4000, 2), "B1_long": (1, 100_000, 2), "B16k": (16384, 4000, 6),
        "B1024": (1024, 4000, 2)}
QUICK = {"B1": (1, 200, 2), "B1_long": (1, 2000, 2), "B16k": (32, 200, 6), "B1024": (8, 200, 2)}


def run_case(rows, errors, *args, **kw):
    """``bench_case`` that records a failure (out of memory, say) and goes on."""
    try:
        row, sol = bench_case(*args, **kw)
    except Exception as err:
        errors.append({"args": [str(a) for a in args[:6]], "kw": {k: str(v) for k, v in kw.items()
                                                                  if k != "floors"},
                       "error": f"{type(err).__name__}: {err}"[:2000]})
        print(f"FAILED {args[:6]} {kw.get('call', 'direct')}: {errors[-1]['error'][:300]}",
              flush=True)
        return None
    rows.append(row)
    print(format_row(row), flush=True)
    del sol
    return row


def accuracy(batch, n_steps, dof, methods):
    """Relative max error of u, float32 and float64 per strategy, against sequential float64."""
    out = []
    for method in methods:
        u = {}
        for dtype in (jnp.float64, jnp.float32):
            system, weights, ref, x0 = problem(batch, dof, dtype, n_steps)
            for strategy in STRATEGIES:
                sol = lqt.solve(system, weights, ref, DT, x0, method=method, strategy=strategy,
                                outputs=("u",))
                u[jnp.dtype(dtype).name, strategy] = np.asarray(sol.u, np.float64)
        base = u["float64", "sequential"]
        scale = np.abs(base).max()
        for (dtype, strategy), ui in u.items():
            if (dtype, strategy) == ("float64", "sequential"):
                continue
            err = float(np.abs(ui - base).max() / scale)
            out.append({"method": method, "batch": batch, "N": n_steps, "dof": dof,
                        "dtype": dtype, "strategy": strategy, "reference": "float64 sequential",
                        "rel_u_err": err})
            print(f"accuracy {method:10s} {dtype:7s} {strategy:10s} vs float64 sequential: "
                  f"rel max |du| {err:.2e}", flush=True)
    return out


def _memory(compiled):
    try:
        stats = compiled.memory_analysis()
    except Exception as err:  # not every backend has it
        return {"unavailable": f"{type(err).__name__}: {err}"}
    if stats is None:
        return {"unavailable": "memory_analysis() returned None"}
    return {k: int(getattr(stats, k)) for k in dir(stats)
            if k.endswith("_in_bytes") and isinstance(getattr(stats, k), int)}


def _total_cost_fn(system, P, ref, x0, method, strategy):
    """``Q -> sum of the cost`` of the solve (the function that is differentiated)."""

    def total_cost(Q):
        sol = lqt.solve(system, lqt.Weights(Q=Q, P=P), ref, DT, x0, method=method,
                        strategy=strategy, outputs=("cost",))
        return jnp.sum(sol.cost)

    return total_cost


def reverse_memory(n_steps, dof, methods, repeats):
    """``jax.grad`` of the summed cost w.r.t. Q at B = 1: compiled memory and time, float32."""
    out = []
    for method in methods:
        system, weights, ref, x0 = problem(1, dof, jnp.float32, n_steps)
        Q = weights.Q
        for strategy in STRATEGIES:
            total_cost = _total_cost_fn(system, weights.P, ref, x0, method, strategy)
            row = {"method": method, "batch": 1, "N": n_steps, "dof": dof, "dtype": "float32",
                   "strategy": strategy, "wrt": "Q (scalar)"}
            try:
                for name, f in (("forward", total_cost), ("grad", jax.grad(total_cost))):
                    start = time.perf_counter()
                    compiled = jax.jit(f).lower(Q).compile()
                    row[f"{name}_compile_s"] = time.perf_counter() - start
                    row[f"{name}_memory"] = _memory(compiled)
                    _, run, val = timed(lambda c=compiled, Q=Q: c(Q), repeats)
                    row[f"{name}_run_s"] = run
                    row[f"{name}_value"] = float(val)
            except Exception as err:
                row["error"] = f"{type(err).__name__}: {err}"[:2000]
            temp = row.get("grad_memory", {}).get("temp_size_in_bytes")
            if temp is not None:
                row["grad_temp_bytes_per_step"] = temp / n_steps
            out.append(row)
            fm, gm = row.get("forward_memory", {}), row.get("grad_memory", {})
            temp = [m.get("temp_size_in_bytes") for m in (fm, gm)]
            print(f"reverse {method:10s} {strategy:10s} N={n_steps}: temp bytes forward "
                  f"{temp[0]}, grad {temp[1]}; grad run {row.get('grad_run_s', float('nan')):.3f}"
                  f" s {row.get('error', '')}", flush=True)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_gpu.json")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for a CPU test")
    parser.add_argument("--repeats", type=int, default=None, help="default 5 (3 for N = 100000)")
    parser.add_argument("--methods", default="continuous",
                        help="comma-separated: continuous,discrete")
    parser.add_argument("--fused-max-batch", type=int, default=4096,
                        help="skip the fused strategy above this batch (its compile takes minutes)")
    args = parser.parse_args(argv)
    sizes = QUICK if args.quick else FULL
    repeats = args.repeats or (2 if args.quick else 5)
    long_repeats = args.repeats or (2 if args.quick else 3)
    methods = [m for m in args.methods.split(",") if m]
    t_start = time.perf_counter()
    info = machine_info()
    print(info, flush=True)
    if info["backend"] == "cpu" and not args.quick:
        print("warning: no accelerator; this is the GPU benchmark", flush=True)
    print(HEADER, flush=True)
    rows, errors, floors = [], [], {}
    acc, rev, skipped = [], [], []

    def report(done):
        return {
            "machine": info, "device_kind": info["device_kind"], "quick": args.quick,
            "complete": done, "skipped": skipped,
            "problem": {"dt": DT, "q": 1e4, "p": 1.0, "dtype": "float32"},
            "floor": "jitted r (B,N+1,p) -> x,u,y,h-shaped arrays by elementwise ops; bytes = "
                     "read r + write x,u,y,h",
            "rows": rows, "accuracy": acc, "reverse_mode": rev, "errors": errors,
            "wall_s": time.perf_counter() - t_start,
        }

    for case, (batch, n_steps, dof) in sizes.items():
        calls = ("direct", "jit") if case == "B16k" else ("direct",)
        reps = long_repeats if case == "B1_long" else repeats
        for method in methods:
            for strategy in STRATEGIES:
                if strategy == "fused" and batch > args.fused_max_batch:
                    # Pallas' fused kernel compiled for over 5 minutes at B = 16384 (H100, jax
                    # 0.11.2); skipped so that one run answers everything else
                    skipped.append(f"{case} {method} fused (B {batch} > --fused-max-batch)")
                    print(f"skipped {skipped[-1]}", flush=True)
                    continue
                for call in calls:
                    run_case(rows, errors, case, batch, dof, jnp.float32, method, strategy, reps,
                             floors, n_steps=n_steps, call=call)
                    save_json(Path(args.out), report(False))  # partial: a run cut off keeps it
    b1 = sizes["B1"]
    acc += accuracy(b1[0], b1[1], b1[2], methods)
    save_json(Path(args.out), report(False))
    lng = sizes["B1_long"]
    rev += reverse_memory(lng[1], lng[2], methods, long_repeats)
    report = report(True)
    print("\n" + HEADER)
    for r in rows:
        print(format_row(r))
    out = save_json(Path(args.out), report)
    print(f"wrote {out} in {report['wall_s']:.0f} s on {info['device_kind']}")


if __name__ == "__main__":
    main()
