"""``lqt.ilqt`` beside trajax's ``ilqr`` on the same nonlinear tracking problems (issue 21 item 4).

Problems (``lqtjax.plants.nonlinear``, RK4, dt = 0.05 s, N = 60 steps, float64, u_init = 0):

- pendulum: ``x = (theta, omega)``, references ``theta_r = a sin(pi t / T + phase)``, ``a`` in
  [0.5, 2.5] rad, Q = diag(10, 0.1), P = 0.01, S = diag(100, 1);
- 2-link arm (vertical plane): from hanging down to a random joint target along a smoothstep,
  Q = diag(100, 100, 0.1, 0.1), P = 0.01, S = diag(1000, 1000, 1, 1).

The same cost for both: ``1/2 sum_{k<N} (e_k'Q e_k + u_k'P u_k) + 1/2 e_N'S e_N`` (trajax's
``cost(x, u, t)``, with its terminal term at t = N). ``lqt.ilqt`` runs with its default settings;
trajax's ``ilqr`` with ``grad_norm_threshold = 1e-8`` (default 1e-4 stops early), ``maxiter =
100``, the rest at its defaults. B paths in one call: ``lqt.ilqt`` batches internally, trajax
under ``jax.jit(jax.vmap(...))``; every solver is called under ``jax.jit`` on arrays already on
the device, so that the rows time the compiled solves (a direct call of ``lqt.ilqt`` adds its
argument checks and conversions, a few ms on the 2-core CPU). The solvers of one problem and B
are called in turn, ``--repeats`` rounds after their first (compiling) calls, so that the
shared machine's changing load falls on each alike. Per row: the compile (first call less the
median), the median wall time of the ``--repeats`` calls (their minimum too in the JSON), the
mean and max iterations, time per path, time per iteration (wall / max iterations: a batch
iterates until its slowest path), the mean final cost and the largest relative cost difference
to the other solver, path by path.

trajax is not on PyPI under that name (PyPI's ``trajax`` is another project): install the
``bench-peers`` extra (google/trajax from its source, pyproject.toml) or put its source on
``PYTHONPATH``; without it the trajax rows are skipped with a message. Measured figures:
experiments/README.md.

Usage::

    PYTHONPATH=.:/path/to/trajax-src python experiments/ilqt_vs_trajax.py \\
        [--out results/ilqt_vs_trajax.json] [--batches 1,256] [--repeats 3] [--quick]
        [--vmap-rows]

``--quick``: B = 1 and 4, one repeat (for testing). ``--vmap-rows``: also ``lqt.ilqt`` of one
path ``jax.vmap``-ed over the batch (``jax.jit(jax.vmap(...))``, the batch-first layout that
``lqt.ilqt`` used for a batch before its batched iteration), to compare the two in one run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from bench_solve import machine_info  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax.files.atomic import save_json  # noqa: E402

DT, N = 0.05, 60

try:
    from trajax import optimizers as trajax_opt
except ImportError:
    trajax_opt = None


def pendulum(B, rng):
    t = np.linspace(0, 1, N + 1)
    a, ph = rng.uniform(0.5, 2.5, (B, 1)), rng.uniform(0, 0.5, (B, 1))
    r = np.stack([a * np.sin(np.pi * t + ph), a * np.pi * np.cos(np.pi * t + ph)], -1)
    W = lqt.Weights(Q=np.diag([10.0, 0.1]), P=0.01, S=np.diag([100.0, 1.0]))
    return lqt.nonlinear.pendulum(DT), W, r, r[:, 0] * 0


def arm(B, rng):
    t = np.linspace(0, 1, N + 1)[None, :, None]
    s, ds = 3 * t ** 2 - 2 * t ** 3, 6 * t - 6 * t ** 2  # smoothstep and its rate (T = 1 s)
    start = np.array([-np.pi / 2, 0.0])
    goal = start + rng.uniform([0.5, -1.0], [2.0, 1.5], (B, 2))[:, None]
    q, dq = start + s * (goal - start), ds * (goal - start)
    r = np.concatenate([q, dq], -1)
    W = lqt.Weights(Q=np.diag([100.0, 100.0, 0.1, 0.1]), P=0.01,
                    S=np.diag([1000.0, 1000.0, 1.0, 1.0]))
    return lqt.nonlinear.two_link_arm(DT), W, r, r[:, 0]


PROBLEMS = {"pendulum": (pendulum, 1), "arm": (arm, 2)}


def ilqt_solve(step, W, r, x0, m, vmapped=False):
    """``(solve, read)``: a call of ``lqt.ilqt`` on the batch, and ``read(out) -> (iterations,
    cost, all converged)``."""
    u0 = jnp.zeros((N, m))
    W = lqt.Weights(*(jnp.asarray(w) for w in W))
    fn = jax.jit(lambda r, x0: lqt.ilqt(step, W, r, x0, u0))
    if vmapped:  # one path per call, vmap-ed: the batch-first layout of lqtjax <= issue 21.3
        fn = jax.jit(jax.vmap(lambda r, x0: lqt.ilqt(step, W, r, x0, u0)))
    r, x0 = jnp.asarray(r), jnp.asarray(x0)
    solve = lambda: fn(r, x0)  # noqa: E731

    def read(sol):
        ok = np.asarray(sol.status) == lqt.core.ilqt.CONVERGED
        return np.asarray(sol.iterations), np.asarray(sol.cost), bool(ok.all())

    return solve, read


def trajax_solve(step, W, r, x0, m):
    """As :func:`ilqt_solve` for trajax's ``ilqr`` under ``jax.jit(jax.vmap(...))``."""
    Q, P, S = (jnp.asarray(a) for a in (W.Q, W.P * np.eye(m), W.S))

    def solve(r, x0):
        def cost(x, u, t):
            e = x - r[t]
            return 0.5 * jnp.where(t == N, e @ S @ e, e @ Q @ e + u @ P @ u)

        out = trajax_opt.ilqr(cost, lambda x, u, t: step(x, u), x0, jnp.zeros((N, m)),
                              maxiter=100, grad_norm_threshold=1e-8)
        return out[2], out[6]  # obj, iteration

    fn = jax.jit(jax.vmap(solve))
    r, x0 = jnp.asarray(r), jnp.asarray(x0)
    return (lambda: fn(r, x0)), (lambda out: (np.asarray(out[1]), np.asarray(out[0]), True))


def in_turn(solves: dict, repeats: int) -> dict:
    """``{name: (first_s, runs_s, out)}``: each solve's first call (it compiles), then
    ``repeats`` rounds that call every solve once in turn, each call waited for, so that a
    change in the shared machine's load falls on all of them alike."""
    first, runs, outs = {}, {k: [] for k in solves}, {}
    for k, fn in solves.items():
        start = time.perf_counter()
        outs[k] = jax.block_until_ready(fn())
        first[k] = time.perf_counter() - start
    for _ in range(repeats):
        for k, fn in solves.items():
            outs[k] = None
            start = time.perf_counter()
            outs[k] = jax.block_until_ready(fn())
            runs[k].append(time.perf_counter() - start)
    return {k: (first[k], runs[k], outs[k]) for k in solves}


def row(name, solver, B, first, runs, its, cost, ok):
    wall = statistics.median(runs)
    return {"problem": name, "solver": solver, "B": B, "compile_s": first - wall,
            "wall_s": wall, "wall_min_s": min(runs), "per_path_ms": 1e3 * wall / B,
            "per_iteration_ms": 1e3 * wall / max(int(its.max()), 1),
            "iterations_mean": float(its.mean()), "iterations_max": int(its.max()),
            "cost_mean": float(cost.mean()), "all_converged": ok, "_cost": cost}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/ilqt_vs_trajax.json")
    ap.add_argument("--batches", default="1,256")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--vmap-rows", action="store_true",
                    help="also time lqt.ilqt vmap-ed over single paths (the batch-first layout "
                         "before the batched iteration) at B > 1")
    args = ap.parse_args(argv)
    batches = [1, 4] if args.quick else [int(b) for b in args.batches.split(",")]
    repeats = 1 if args.quick else args.repeats
    if trajax_opt is None:
        print("trajax not importable (put google/trajax's source on PYTHONPATH): its rows are "
              "skipped", file=sys.stderr)
    rows = []
    for name, (make, m) in PROBLEMS.items():
        for B in batches:
            step, W, r, x0 = make(B, np.random.default_rng(B))
            solvers = {"lqt.ilqt": ilqt_solve(step, W, r, x0, m)}
            if args.vmap_rows and B > 1:
                solvers["lqt.ilqt vmap"] = ilqt_solve(step, W, r, x0, m, vmapped=True)
            if trajax_opt is not None:
                solvers["trajax.ilqr"] = trajax_solve(step, W, r, x0, m)
            timed = in_turn({k: v[0] for k, v in solvers.items()}, repeats)
            got = {k: row(name, k, B, first, runs, *solvers[k][1](out))
                   for k, (first, runs, out) in timed.items()}
            mine, peer = got["lqt.ilqt"], got.get("trajax.ilqr")
            if "lqt.ilqt vmap" in got:
                old = got["lqt.ilqt vmap"]
                old["max_rel_cost_diff_to_batched"] = float(
                    np.max(np.abs(old["_cost"] - mine["_cost"]) / mine["_cost"]))
                mine["speedup_over_vmap"] = old["wall_s"] / mine["wall_s"]
            for mi in got.values():
                if peer is not None and mi is not peer:
                    mi["max_rel_cost_diff"] = float(
                        np.max(np.abs(mi["_cost"] - peer["_cost"]) / peer["_cost"]))
                    mi["lqt_lower_cost_paths"] = int(np.sum(mi["_cost"] < peer["_cost"]))
                    mi["speedup_per_path"] = peer["wall_s"] / mi["wall_s"]
                    mi["speedup_per_path_min"] = peer["wall_min_s"] / mi["wall_min_s"]
                rows.append(mi)
            if peer is not None:
                peer["max_rel_cost_diff"] = mine["max_rel_cost_diff"]
    for r in rows:
        r.pop("_cost")
    cols = ("problem", "solver", "B", "iterations_mean", "iterations_max", "per_iteration_ms",
            "per_path_ms", "wall_s", "compile_s", "cost_mean", "max_rel_cost_diff",
            "speedup_per_path")
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(f"{r.get(c, '-'):.4g}" if isinstance(r.get(c), float) else
                         str(r.get(c, "-")) for c in cols))
    save_json(Path(args.out), {"machine": machine_info(), "N": N, "dt": DT,
                               "trajax": trajax_opt is not None, "rows": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
