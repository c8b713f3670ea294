"""Where a large-batch solve spends its time: ``lqt.solve_plan`` stage by stage (issue 20).

``lqt.solve_plan`` runs, for each batch of references, the stages of
:func:`lqtjax.core.solve.solve_core`: the references to the batch-last layout, the adjoint
pass (17), the forward pass (19), the control (13), the cost, the status and the outputs back
to the caller's layout. Here each stage is jitted on its own (same functions, same arguments),
timed after its compile (median of repeats) and compared with the memory floor of
``bench_solve.py`` (read the references once, write x, u, y, h once) and with the whole
``solve_plan`` (all outputs, and ``u`` only) in the same process. A row of the JSON is written as
soon as it is measured (``complete: false`` until the end), so a run cut off by a timeout keeps
what it measured.

Usage (a GPU; on a CPU use small sizes, e.g. ``--batch 64 --steps 400``)::

    python experiments/profile_solve_stages.py [--out results/profile_solve_stages.json]
        [--batch 16384] [--steps 4000] [--dof 6] [--strategies fused,parallel] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import lqtjax as lqt  # noqa: E402
from lqtjax.core import solve as S  # noqa: E402
from lqtjax.core.adjoint import adjoint_pass, terminal_adjoint, terminal_step  # noqa: E402
from lqtjax.core.forward import forward_pass  # noqa: E402
from lqtjax.core.linalg import mv  # noqa: E402
from lqtjax.core.schemes import SCHEMES  # noqa: E402
from lqtjax.core.strategies import Sequential  # noqa: E402
from lqtjax.core.sweep import backward_sweep, chunk_for, forward_sweep  # noqa: E402


def _times(fn, args, repeats):
    """``(compile_s, run_s, out)``: lower+compile of ``jax.jit(fn)``, then the median run."""
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    out = jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        out = None
        start = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - start)
    return compile_s, statistics.median(runs), out


def stages(plan, ref, x0):
    """``[(name, fn, args)]``: the stages of ``solve_core`` for one coupled, finite plan."""
    core = plan.cores[0]
    scheme, strat = SCHEMES[plan.method], S.choose(plan.strategy)
    model, ric, gains, maps = core.model, core.ric, core.gains, core.maps
    n = model.system.n_states

    def lanes(r, x0):
        return (jnp.moveaxis(r.reshape((-1, *r.shape[-2:])), 0, -1),
                x0.reshape((-1, n)).T)

    r_l, x0_l = jax.jit(lanes)(ref, x0)

    def adjoint(r):
        h_prev = terminal_step(model, r)
        return adjoint_pass(strat, maps, r, terminal_adjoint(scheme, model, ric.R[0], r[-1],
                                                             plan.horizon), h_prev)

    h = jax.jit(adjoint)(r_l)

    def forward(h, r, x0):
        return forward_pass(strat, maps, h, r, x0)

    x = jax.jit(forward)(h, r_l, x0_l)

    def control(x, h, r):
        return scheme.control(gains, x, h, r)

    u = jax.jit(control)(x, h, r_l)

    def cost(x, u, h, r):
        return scheme.cost(model, gains, x, u, h, r)

    def public(x, u, h):
        def back(a):
            return jnp.moveaxis(a, -1, 0)
        return back(x), back(u), back(h), back(mv(model.system.D, x))

    def status(x, u, h, r):
        ok = jnp.all(jnp.isfinite(x), axis=(0, 1)) & jnp.all(jnp.isfinite(h), axis=(0, 1))
        return ok & jnp.all(jnp.isfinite(u), axis=(0, 1)) & jnp.all(jnp.isfinite(r), axis=(0, 1))

    return [("layout in (r, x0 to batch-last)", lanes, (ref, x0)),
            ("adjoint pass (17)", adjoint, (r_l,)),
            ("forward pass (19)", forward, (h, r_l, x0_l)),
            ("control (13)", control, (x, h, r_l)),
            ("cost", cost, (x, u, h, r_l)),
            ("status reductions", status, (x, u, h, r_l)),
            ("layout out (x, u, h, y to the caller's)", public, (x, u, h))]


def sweep_stages(plan, ref, x0):
    """``[(name, fn, args)]``: the two sweeps of :mod:`lqtjax.core.sweep` (sequential)."""
    core = plan.cores[0]
    scheme, model = SCHEMES[plan.method], core.model
    n = model.system.n_states
    r = ref.reshape((-1, *ref.shape[-2:]))
    x0_l = x0.reshape((-1, n)).T

    def backward(r):
        tail = jnp.moveaxis(r[:, -2:], 0, -1)
        h_N = terminal_adjoint(scheme, model, core.ric.R[0], tail[-1], plan.horizon)
        return backward_sweep(core.sweep[0], r, h_N, terminal_step(model, tail), public=True,
                              chunk=chunk_for(S.OUTPUTS))

    h0, hs, _ = jax.jit(backward)(r)

    def forward(r, x0, h0, hs):
        return forward_sweep(scheme, core, core.sweep, r, x0, h0, hs, set(S.OUTPUTS),
                             chunk=chunk_for(S.OUTPUTS))

    return [("backward sweep (h, both layouts)", backward, (r,)),
            ("forward sweep (x, u, y, cost, checks)", forward, (r, x0_l, h0, hs))]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/profile_solve_stages.json")
    ap.add_argument("--batch", type=int, default=16384)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--dof", type=int, default=6)
    ap.add_argument("--strategies", default="fused,parallel")
    ap.add_argument("--method", default="continuous")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    from bench_solve import DT, measure_floor, problem

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {"device": str(jax.devices()[0]), "jax": jax.__version__, "batch": args.batch,
              "steps": args.steps, "dof": args.dof, "method": args.method, "dtype": "float32",
              "rows": [], "complete": False}

    def emit(row):
        report["rows"].append(row)
        out.write_text(json.dumps(report, indent=1))
        print(f"{row['strategy']:9s} {row['stage']:52s} compile {row['compile_s']:7.2f} s  "
              f"run {1e3 * row['run_s']:9.3f} ms  {row.get('x_floor', float('nan')):7.2f}x "
              "floor", flush=True)

    system, weights, ref, x0 = problem(args.batch, args.dof, jnp.float32, n_steps=args.steps)
    floor = measure_floor(ref, system.n_states, system.n_inputs, args.repeats)
    report["floor"] = floor
    fl = floor["floor_s"]
    print(f"floor {1e3 * fl:.3f} ms ({floor['floor_GBps']:.0f} GB/s)", flush=True)
    with jax.default_matmul_precision("highest"):
        for strategy in args.strategies.split(","):
            start = time.perf_counter()
            plan = lqt.prepare(system, weights, DT, args.steps, method=args.method,
                               strategy=strategy, dtype=jnp.float32)
            jax.block_until_ready(plan)
            emit({"strategy": strategy, "stage": "prepare (first call)",
                  "compile_s": time.perf_counter() - start, "run_s": float("nan")})
            swept = getattr(S.choose(strategy), "sweeps", False)
            for outputs in (S.OUTPUTS, ("u",)):
                def whole(plan, ref, x0, outputs=outputs):
                    return S.solve_core(plan.cores[0], ref, x0, dt=plan.dt, method=plan.method,
                                        horizon=plan.horizon, strategy=plan.strategy,
                                        outputs=outputs)
                for sweeps in ((True, False) if swept else (False,)):
                    Sequential.sweeps = sweeps  # read when solve_core is traced
                    jax.clear_caches()  # so that the other variant's trace is not reused
                    try:
                        c, r, _ = _times(whole, (plan, ref, x0), args.repeats)
                    finally:
                        Sequential.sweeps = True
                    how = " (two sweeps)" if sweeps else (" (stage by stage)" if swept else "")
                    emit({"strategy": strategy,
                          "stage": f"solve_core outputs={','.join(outputs)}{how}",
                          "compile_s": c, "run_s": r, "x_floor": r / fl})
            total = 0.0
            for name, fn, fargs in (sweep_stages(plan, ref, x0) if swept else []):
                c, r, _ = _times(fn, fargs, args.repeats)
                total += r
                emit({"strategy": strategy, "stage": name, "compile_s": c, "run_s": r,
                      "x_floor": r / fl})
            if swept:
                emit({"strategy": strategy, "stage": "sum of the sweeps",
                      "compile_s": float("nan"), "run_s": total, "x_floor": total / fl})
            total = 0.0
            for name, fn, fargs in stages(plan, ref, x0):
                c, r, _ = _times(fn, fargs, args.repeats)
                total += r
                emit({"strategy": strategy, "stage": name, "compile_s": c, "run_s": r,
                      "x_floor": r / fl})
            emit({"strategy": strategy, "stage": "sum of the stages", "compile_s": float("nan"),
                  "run_s": total, "x_floor": total / fl})
            del plan
    report["complete"] = True
    out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
