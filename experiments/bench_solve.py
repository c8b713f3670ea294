"""CPU benchmark of ``lqt.solve`` against its memory floor and against peer solvers.

Cases (N = 4000, dt = 1e-3, q = 1e4 on position, p = 1, double integrator per axis, random
waypoint references, x0 at rest on r_0), each for ``method`` continuous and discrete and
``strategy`` sequential and parallel:

- B = 1, float64, 2 DOF; B = 1024, float32, 2 and 6 DOF (all outputs);
- the fixed cost of a direct call: ``lqt.solve`` direct vs inside the caller's ``jax.jit``,
  B = 1, 2 DOF, ``outputs=("u",)``, float64 and float32, N = 400, the run's N and 10, both
  solving the coupled problem (``decouple=False``: the same program, so the difference is the
  direct call's own cost; target: direct within 1.2x of jit);
- decoupled plants: 6 DOF, B = 1024, float32, sequential, ``decouple=False`` (one problem of
  n = 12) vs ``decouple=True`` (6 of n = 2, batched), and their ratio, in the same run;
- the two sweeps (issue 20): B = 1024, 2 DOF, float32, sequential, each method, all outputs and
  u only: the per-reference half stage by stage (``Sequential.sweeps = False``, the path before
  ``lqtjax.core.sweep``) against the two sweeps, both compiled ahead of time and timed
  interleaved inside the caller's ``jit``, with the floor, in the same run;
- peers, each optional (skipped with a note when not importable), float64, 2 DOF: lqrax and
  trajax (``vmap`` over a batch), Drake (B = 1), SciPy ``solve_ivp`` (a few references); per
  reference time and ``max |u_peer - u_lqtjax| / max |u_lqtjax|`` on the same problem
  (``experiments/peers.py`` says how each peer is given it).

For every case: compile time (first call less the median), run time (median of repeats after
compilation), and the *memory floor*: the time of a jitted kernel, measured in the same process,
that reads r ``(B, N+1, p)`` and writes arrays of the shapes of x, u, y, h with cheap
elementwise ops (a lower bound of any solve that returns them), its bytes/s, and run / floor.

Usage::

    python experiments/bench_solve.py [--out results/bench_solve.json] [--quick]
        [--peers lqrax,trajax,drake,scipy | none] [--peer-batch 64] [--scipy-refs 2]
        [--sections cases,fixed,decoupled,peers,sweeps]

``--quick``: N = 400, B = 16 for the large batch, 2 repeats, small peer batches (for testing).
"""

from __future__ import annotations

import argparse
import faulthandler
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

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
import peers  # noqa: E402

import lqtjax as lqt  # noqa: E402

try:
    from lqtjax.files.atomic import save_json
except ImportError:  # older checkouts
    from lqtjax.files.atomic import save_json

DT, N, Q, P = 1e-3, 4000, 1e4, 1.0
N_WAYPOINTS, SPEED, EXTENT = 6, 1.0, 0.5
WATCHDOG_S = 900.0
ALL_OUTPUTS = ("x", "u", "y", "h", "G", "R", "cost")
METHODS = ("continuous", "discrete")
STRATEGIES = ("sequential", "blocked", "parallel")
if jax.default_backend() != "cpu":  # Pallas kernels: compiled on a GPU, interpreted (slow) on CPU
    STRATEGIES += ("fused",)
SECTIONS = ("cases", "fixed", "decoupled", "peers", "sweeps")


# ----------------------------------------------------------------------------- helpers


def problem(batch, dof, dtype, n_steps=N, seed=0):
    """``(system, weights, reference (B, N+1, dof), x0 (B, 2 dof))`` of the benchmark."""
    system = lqt.systems.double_integrator(dof, dtype=dtype)
    weights = lqt.Weights(Q=jnp.asarray(Q, dtype), P=jnp.asarray(P, dtype))
    key = jax.random.PRNGKey(seed)
    ref = lqt.references.random_waypoint_paths(key, batch, N_WAYPOINTS, dof, DT, n_steps,
                                               speed=SPEED, extent=EXTENT).astype(dtype)
    return system, weights, ref, lqt.rest_state(system, ref[:, 0]).astype(dtype)


def timed(fn, repeats, watchdog_s=WATCHDOG_S):
    """``(first_s, median_s, out)``: the first call (compiles) and the median of ``repeats``.

    If one case takes longer than ``watchdog_s``, every thread's stack goes to stderr (a hang of
    the XLA CPU runtime was seen twice on a loaded 2-core machine; the run goes on).
    """
    faulthandler.dump_traceback_later(watchdog_s, repeat=True)
    try:
        return _timed(fn, repeats)
    finally:
        faulthandler.cancel_dump_traceback_later()


def run_times(fn, repeats):
    """``(first_s, runs_s, out)``: the first call of ``fn`` (it compiles), then ``repeats``
    timed calls, each waited for; shared by the benchmarks of this folder."""
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        out = None  # free the last result first (the large GPU cases)
        start = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - start)
    return first, runs, out


def _timed(fn, repeats):
    first, runs, out = run_times(fn, repeats)
    return first, statistics.median(runs), out


def floor_kernel(n, m):
    """Jitted ``r (B, N+1, p) -> (x, u, y, h)`` of shapes ``(B, N+1, n | m | p | n)``.

    Each output is a different cheap elementwise function of r (tiled along the last axis to
    the width), so that XLA must read r once and write every output in full.
    """

    def widen(a, k):
        p = a.shape[-1]
        reps = -(-k // p)
        return jnp.tile(a, (1, 1, reps))[..., :k]

    def kernel(r):
        return (widen(2.0 * r + 1.0, n), widen(3.0 * r - 1.0, m), r + 0.5, widen(1.0 - r, n))

    return jax.jit(kernel)


def measure_floor(ref, n, m, repeats, cache=None):
    """The memory floor for ``ref`` and state/input sizes ``n``, ``m`` (cached by shape)."""
    key = (ref.shape, ref.dtype.name, n, m)
    if cache is not None and key in cache:
        return cache[key]
    kernel = floor_kernel(n, m)
    _, run, _ = timed(lambda: kernel(ref), max(repeats, 3))
    B, K, p = ref.shape
    nbytes = ref.dtype.itemsize * B * K * (p + n + m + p + n)
    out = {"floor_s": run, "floor_bytes": nbytes, "floor_GBps": nbytes / run / 1e9}
    if cache is not None:
        cache[key] = out
    return out


def solve_call(system, weights, ref, x0, call="direct", *, dt=DT, **kw):
    """A thunk that runs ``lqt.solve`` directly or inside the caller's ``jax.jit``."""
    if call == "direct":
        return lambda: lqt.solve(system, weights, ref, dt, x0, **kw)
    jitted = jax.jit(lambda s, w, r, x: lqt.solve(s, w, r, dt, x, **kw))
    return lambda: jitted(system, weights, ref, x0)


def bench_case(case, batch, dof, dtype, method, strategy, repeats, floors, *, n_steps=N,
               call="direct", outputs=ALL_OUTPUTS, dt=DT, decouple=False):
    """One benchmark row (and the solution)."""
    system, weights, ref, x0 = problem(batch, dof, dtype, n_steps)
    fn = solve_call(system, weights, ref, x0, call, dt=dt, method=method, strategy=strategy,
                    outputs=outputs, decouple=decouple)
    first, run, sol = timed(fn, repeats)
    floor = measure_floor(ref, system.n_states, system.n_inputs, repeats, floors)
    row = {"case": case, "batch": batch, "N": n_steps, "dof": dof,
           "dtype": jnp.dtype(dtype).name, "method": method, "strategy": strategy, "call": call,
           "outputs": list(outputs), "decouple": decouple,
           "compile_s": max(first - run, 0.0), "run_s": run,
           "per_ref_us": 1e6 * run / batch, **floor, "ratio_to_floor": run / floor["floor_s"],
           "repeats": repeats}
    return row, sol


HEADER = (f"{'case':10s} {'B':>6s} {'N':>6s} {'dof':>3s} {'dtype':7s} {'method':10s} "
          f"{'strategy':10s} {'call':6s} {'compile s':>9s} {'run ms':>10s} {'us/ref':>10s} "
          f"{'floor ms':>9s} {'GB/s':>6s} {'x floor':>8s}")


def format_row(r):
    return (f"{r['case']:10s} {r['batch']:6d} {r['N']:6d} {r['dof']:3d} {r['dtype']:7s} "
            f"{r['method']:10s} {r['strategy']:10s} {r['call']:6s} {r['compile_s']:9.2f} "
            f"{1e3 * r['run_s']:10.3f} {r['per_ref_us']:10.1f} {1e3 * r['floor_s']:9.3f} "
            f"{r['floor_GBps']:6.1f} {r['ratio_to_floor']:8.1f}")


def machine_info():
    dev = jax.devices()[0]
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "device": str(dev),
            "device_kind": dev.device_kind, "backend": jax.default_backend(),
            "jax": jax.__version__, "python": platform.python_version()}


# ----------------------------------------------------------------------------- sections


def fixed_cost(n_steps, repeats, floors):
    """Direct ``lqt.solve`` vs the same call inside the caller's ``jax.jit`` at B = 1 (u only).

    Both solve the coupled problem (``decouple=False``; under the caller's jit the plant is
    traced, so it would be coupled anyway): the same compiled program, so their difference is
    the fixed cost of the direct call alone (validation, host checks, the status read-back).
    The two are timed interleaved (direct, jit, direct, ...) so that drifting load on a shared
    machine hits both alike; the ratio is of the medians. At N = 10 the solve is nearly free.
    """
    rows, summary = [], []
    for dtype in (jnp.float64, jnp.float32):
        name = jnp.dtype(dtype).name
        for method in METHODS:
            for n in sorted({n_steps, 400, 10}, reverse=True):
                system, weights, ref, x0 = problem(1, 2, dtype, n)
                fns = {call: solve_call(system, weights, ref, x0, call, method=method,
                                        strategy="sequential", outputs=("u",),
                                        decouple=False)
                       for call in ("jit", "direct")}
                first, runs = {}, {call: [] for call in fns}
                for call, fn in fns.items():
                    start = time.perf_counter()
                    jax.block_until_ready(fn())
                    first[call] = time.perf_counter() - start
                for _ in range(repeats):
                    for call, fn in fns.items():
                        start = time.perf_counter()
                        jax.block_until_ready(fn())
                        runs[call].append(time.perf_counter() - start)
                med = {call: statistics.median(t) for call, t in runs.items()}
                if n == n_steps:
                    floor = measure_floor(ref, system.n_states, system.n_inputs, repeats,
                                          floors)
                    for call in fns:
                        row = {"case": "fixed", "batch": 1, "N": n, "dof": 2, "dtype": name,
                               "method": method, "strategy": "sequential", "call": call,
                               "outputs": ["u"], "decouple": False,
                               "compile_s": max(first[call] - med[call], 0.0),
                               "run_s": med[call], "per_ref_us": 1e6 * med[call], **floor,
                               "ratio_to_floor": med[call] / floor["floor_s"],
                               "repeats": repeats, "min_s": min(runs[call])}
                        rows.append(row)
                        print(format_row(row), flush=True)
                summary.append({"method": method, "N": n, "dtype": name,
                                "direct_s": med["direct"], "jit_s": med["jit"],
                                "direct_min_s": min(runs["direct"]),
                                "jit_min_s": min(runs["jit"]),
                                "ratio": med["direct"] / med["jit"],
                                "fixed_cost_us": 1e6 * (med["direct"] - med["jit"]),
                                "target_ratio": 1.2,
                                "meets_target": med["direct"] <= 1.2 * med["jit"]})
    return rows, summary


def decoupled_section(n_steps, batch, repeats, floors, dof=6):
    """Coupled (n = 2 dof) vs decoupled (dof blocks of n = 2) solve of the same problem."""
    rows, summary = [], []
    for method in METHODS:
        got = {}
        for decouple in (False, True):
            row, sol = bench_case(f"dec{dof}", batch, dof, jnp.float32, method, "sequential",
                                  repeats, floors, n_steps=n_steps, decouple=decouple)
            rows.append(row)
            print(format_row(row) + f"  decouple={decouple}", flush=True)
            got[decouple] = (row, np.asarray(sol.u))
        (coupled, u_c), (dec, u_d) = got[False], got[True]
        summary.append({"method": method, "batch": batch, "N": n_steps, "dof": dof,
                        "dtype": "float32", "coupled_s": coupled["run_s"],
                        "decoupled_s": dec["run_s"],
                        "speedup": coupled["run_s"] / dec["run_s"],
                        "compile_coupled_s": coupled["compile_s"],
                        "compile_decoupled_s": dec["compile_s"],
                        "rel_u_diff": float(np.abs(u_d - u_c).max() / np.abs(u_c).max())})
    return rows, summary


def sweeps_section(n_steps, batch, repeats, floors, dof=2):
    """Stage by stage (``Sequential.sweeps = False``) against the two sweeps, same run.

    Each variant is ``lqt.solve`` inside ``jax.jit`` compiled ahead of time with the flag set
    (the caches cleared in between, so that neither reuses the other's trace); the two are then
    timed interleaved, medians of ``repeats``, against the floor of the same arrays.
    """
    from lqtjax.core.strategies import Sequential

    rows, summary = [], []
    system, weights, ref, x0 = problem(batch, dof, jnp.float32, n_steps)
    floor = measure_floor(ref, system.n_states, system.n_inputs, repeats, floors)
    for method in METHODS:
        for outputs in (ALL_OUTPUTS, ("u",)):
            def fn(s, w, r, x, method=method, outputs=outputs):
                return lqt.solve(s, w, r, DT, x, method=method, strategy="sequential",
                                 outputs=outputs)
            compiled, compile_s = {}, {}
            old = Sequential.sweeps
            try:
                for swept in (False, True):
                    Sequential.sweeps = swept
                    jax.clear_caches()
                    start = time.perf_counter()
                    with jax.default_matmul_precision("highest"):
                        compiled[swept] = jax.jit(fn).lower(system, weights, ref, x0).compile()
                    compile_s[swept] = time.perf_counter() - start
            finally:
                Sequential.sweeps = old
                jax.clear_caches()
            sols = {k: jax.block_until_ready(c(system, weights, ref, x0))
                    for k, c in compiled.items()}
            runs = {k: [] for k in compiled}
            for _ in range(repeats):
                for k, c in compiled.items():
                    start = time.perf_counter()
                    jax.block_until_ready(c(system, weights, ref, x0))
                    runs[k].append(time.perf_counter() - start)
            med = {k: statistics.median(v) for k, v in runs.items()}
            diff = max(float(np.abs(np.asarray(getattr(sols[True], f), np.float64)
                                    - np.asarray(getattr(sols[False], f), np.float64)).max()
                             / np.abs(np.asarray(getattr(sols[False], f), np.float64)).max())
                       for f in outputs if f in ("x", "u", "y", "h", "cost"))
            for swept in (False, True):
                row = {"case": "sweeps" if swept else "staged", "batch": batch, "N": n_steps,
                       "dof": dof, "dtype": "float32", "method": method,
                       "strategy": "sequential", "call": "jit", "outputs": list(outputs),
                       "decouple": False, "sweeps": swept, "compile_s": compile_s[swept],
                       "run_s": med[swept], "min_s": min(runs[swept]),
                       "per_ref_us": 1e6 * med[swept] / batch, **floor,
                       "ratio_to_floor": med[swept] / floor["floor_s"], "repeats": repeats}
                rows.append(row)
                print(format_row(row) + f"  outputs={','.join(outputs)}", flush=True)
            summary.append({"method": method, "outputs": list(outputs), "batch": batch,
                            "N": n_steps, "dof": dof, "staged_s": med[False],
                            "sweeps_s": med[True], "speedup": med[False] / med[True],
                            "staged_x_floor": med[False] / floor["floor_s"],
                            "sweeps_x_floor": med[True] / floor["floor_s"],
                            "floor_s": floor["floor_s"], "max_rel_diff": diff})
    return rows, summary


def peer_section(names, n_steps, repeats, peer_batch, scipy_refs):
    """Each available peer on the benchmark problem (float64, 2 DOF); lqtjax on the same."""
    dof = 2
    system, weights, ref, x0 = problem(peer_batch, dof, jnp.float64, n_steps, seed=1)
    prob = peers.Problem(*(np.asarray(a) for a in system), q=Q, p=P, dt=DT,
                         ref=np.asarray(ref), x0=np.asarray(x0))
    lq = {}  # (method, batch) -> (per_ref_s, Solution)
    for method in METHODS:
        for b in sorted({1, peer_batch}):
            fn = solve_call(system, weights, ref[:b], x0[:b], method=method,
                            strategy="sequential")
            _, run, sol = timed(fn, repeats)
            lq[method, b] = (run / b, sol)
    rows = []
    for name in names:
        row = {"peer": name, "version": peers.version(name), "problem": peers.PROBLEM[name]}
        ok, why = peers.importable(name)
        if not ok:
            row["skipped"] = why
            print(f"peer {name}: skipped ({why})", flush=True)
            rows.append(row)
            continue
        method = peers.PROBLEM[name]
        try:
            if name == "lqrax":
                res = peers.run_lqrax(prob, repeats)
            elif name == "trajax":
                res = peers.run_trajax(prob, repeats)
            elif name == "drake":
                res = peers.run_drake(prob.take(1), repeats, np.asarray(lq[method, 1][1].x[0]))
            else:
                res = peers.run_scipy(prob.take(scipy_refs))
        except Exception as err:  # a peer's failure is a result, not the end of the run
            row["failed"] = f"{type(err).__name__}: {err}"
            print(f"peer {name}: failed ({row['failed']})", flush=True)
            rows.append(row)
            continue
        b = res["batch"]
        # time: lqtjax on the same batch (vmap peers) or one reference per call (Drake, SciPy);
        # accuracy: lqtjax's u of the same references (a prefix of the peer batch)
        lq_b = peer_batch if b == peer_batch else 1
        lq_per_ref = lq[method, lq_b][0]
        u_lq = np.asarray(lq[method, peer_batch][1].u)[:b]
        row.update({
            "batch": b, "N": n_steps, "dtype": "float64", "per_ref_s": res["run_s"] / b,
            "compile_s": res["compile_s"], "lqtjax_batch": lq_b,
            "lqtjax_per_ref_s": lq_per_ref,
            "slowdown_vs_lqtjax": res["run_s"] / b / lq_per_ref,
            "rel_u_err": peers.rel_u_error(res["u"], u_lq),
        })
        if "u_refined" in res:
            k = res["u_refined"].shape[0]
            row[f"rel_u_err_dt_over_{res['refine']}"] = peers.rel_u_error(res["u_refined"],
                                                                          u_lq[:k])
        if "G" in res:
            G = np.asarray(lq[method, 1][1].G)
            row["rel_G_err"] = float(np.abs(res["G"] - G).max() / np.abs(G).max())
            row["gains_only_per_ref_s"] = res["gains_only_s"]
        extra = "".join(f"  {k} {row[k]:.2e}" for k in row
                        if k.startswith("rel_") and k != "rel_u_err")
        print(f"peer {name:7s} {row['version']!s:8s} ({method:10s}) B={b:4d} "
              f"{1e6 * row['per_ref_s']:12.1f} us/ref  (lqtjax {1e6 * lq_per_ref:9.1f}, "
              f"x{row['slowdown_vs_lqtjax']:8.1f})  rel u err {row['rel_u_err']:.2e}{extra}",
              flush=True)
        rows.append(row)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_solve.json")
    parser.add_argument("--quick", action="store_true",
                        help="N = 400, large batch 16, 2 repeats, small peer batches")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--peers", default=",".join(peers.PEERS),
                        help="comma-separated subset of " + ",".join(peers.PEERS) + ", or none")
    parser.add_argument("--peer-batch", type=int, default=None, help="lqrax/trajax batch")
    parser.add_argument("--scipy-refs", type=int, default=None)
    parser.add_argument("--sections", default=",".join(SECTIONS),
                        help="comma-separated subset of " + ",".join(SECTIONS))
    args = parser.parse_args(argv)
    sections = set(args.sections.split(","))
    if sections - set(SECTIONS):
        parser.error(f"unknown sections {sorted(sections - set(SECTIONS))}; choose from "
                     f"{SECTIONS}")
    n_steps = 400 if args.quick else N
    big = 16 if args.quick else 1024
    repeats = args.repeats or (2 if args.quick else 5)
    fixed_repeats = 10 if args.quick else 30
    peer_batch = args.peer_batch or (4 if args.quick else 64)
    scipy_refs = min(args.scipy_refs or (1 if args.quick else 2), peer_batch)
    names = [] if args.peers == "none" else [s for s in args.peers.split(",") if s]
    bad = [s for s in names if s not in peers.PEERS]
    if bad:
        parser.error(f"unknown peers {bad}; choose from {peers.PEERS}")

    print(machine_info(), flush=True)
    print(HEADER, flush=True)
    floors, rows = {}, []
    cases = [("B1", 1, 2, jnp.float64), (f"B{big}", big, 2, jnp.float32),
             (f"B{big}", big, 6, jnp.float32)]
    for case, batch, dof, dtype in cases if "cases" in sections else ():
        for method in METHODS:
            for strategy in STRATEGIES:
                row, _ = bench_case(case, batch, dof, dtype, method, strategy, repeats, floors,
                                    n_steps=n_steps)
                rows.append(row)
                print(format_row(row), flush=True)
    fixed_summary, dec_summary = [], []
    if "fixed" in sections:
        fixed_rows, fixed_summary = fixed_cost(n_steps, fixed_repeats, floors)
        rows += fixed_rows
    for s in fixed_summary:
        print(f"fixed cost ({s['method']}, {s['dtype']}, N={s['N']}): direct "
              f"{1e3 * s['direct_s']:.3f} ms, jit {1e3 * s['jit_s']:.3f} ms (medians), "
              f"difference {s['fixed_cost_us']:.0f} us, ratio {s['ratio']:.2f} (target <= 1.2: "
              f"{'met' if s['meets_target'] else 'MISSED'})", flush=True)
    if "decoupled" in sections:
        dec_rows, dec_summary = decoupled_section(n_steps, big, repeats, floors)
        rows += dec_rows
    for s in dec_summary:
        print(f"decoupled ({s['method']}, {s['dof']} DOF, B={s['batch']}, N={s['N']}, "
              f"{s['dtype']}): coupled {1e3 * s['coupled_s']:.1f} ms, decoupled "
              f"{1e3 * s['decoupled_s']:.1f} ms, speed-up x{s['speedup']:.2f} (compile "
              f"{s['compile_coupled_s']:.2f} s vs {s['compile_decoupled_s']:.2f} s), "
              f"max |du| / max |u| {s['rel_u_diff']:.1e}", flush=True)
    sweep_summary = []
    if "sweeps" in sections:
        sweep_rows, sweep_summary = sweeps_section(n_steps, big, repeats, floors)
        rows += sweep_rows
    for s in sweep_summary:
        print(f"sweeps ({s['method']}, outputs={','.join(s['outputs'])}, B={s['batch']}, "
              f"N={s['N']}): staged {1e3 * s['staged_s']:.1f} ms ({s['staged_x_floor']:.2f}x "
              f"floor), sweeps {1e3 * s['sweeps_s']:.1f} ms ({s['sweeps_x_floor']:.2f}x floor), "
              f"x{s['speedup']:.2f}, max rel diff {s['max_rel_diff']:.1e}", flush=True)
    peer_rows = (peer_section(names, n_steps, repeats, peer_batch, scipy_refs)
                 if "peers" in sections else [])

    report = {
        "machine": machine_info(), "quick": args.quick,
        "problem": {"dt": DT, "N": n_steps, "q": Q, "p": P, "waypoints": N_WAYPOINTS,
                    "speed": SPEED, "extent": EXTENT, "x0": "rest on r_0", "S": 0},
        "floor": "jitted r (B,N+1,p) -> x,u,y,h-shaped arrays by elementwise ops; bytes = "
                 "read r + write x,u,y,h",
        "rows": rows, "fixed_cost": fixed_summary, "decoupled": dec_summary,
        "sweeps": sweep_summary,
        "peers": peer_rows,
    }
    print("\n" + HEADER)
    for r in rows:
        print(format_row(r))
    out = save_json(Path(args.out), report)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
