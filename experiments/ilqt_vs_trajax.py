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
under ``jax.jit(jax.vmap(...))``. Per row: the compile (first call less the median), the median
wall time of ``--repeats`` calls, the mean and max iterations, time per path, time per
iteration (wall / max iterations: a batch iterates until its slowest path), the mean final cost
and the largest relative cost difference to the other solver, path by path.

trajax is not on PyPI under that name (PyPI's ``trajax`` is another project): install the
``bench-peers`` extra (google/trajax from its source, pyproject.toml) or put its source on
``PYTHONPATH``; without it the trajax rows are skipped with a message. Measured figures:
experiments/README.md.

Usage::

    PYTHONPATH=.:/path/to/trajax-src python experiments/ilqt_vs_trajax.py \\
        [--out results/ilqt_vs_trajax.json] [--batches 1,256] [--repeats 3] [--quick]

``--quick``: B = 1 and 4, one repeat (for testing).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from bench_solve import machine_info, run_times  # noqa: E402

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


def run_ilqt(step, W, r, x0, m, repeats):
    u0 = jnp.zeros((N, m))
    first, runs, sol = run_times(lambda: lqt.ilqt(step, W, r, x0, u0), repeats)
    ok = np.asarray(sol.status) == lqt.core.ilqt.CONVERGED
    return first, runs, np.asarray(sol.iterations), np.asarray(sol.cost), bool(ok.all())


def run_trajax(step, W, r, x0, m, repeats):
    Q, P, S = (jnp.asarray(a) for a in (W.Q, W.P * np.eye(m), W.S))

    def solve(r, x0):
        def cost(x, u, t):
            e = x - r[t]
            return 0.5 * jnp.where(t == N, e @ S @ e, e @ Q @ e + u @ P @ u)

        out = trajax_opt.ilqr(cost, lambda x, u, t: step(x, u), x0, jnp.zeros((N, m)),
                              maxiter=100, grad_norm_threshold=1e-8)
        return out[2], out[6]  # obj, iteration

    fn = jax.jit(jax.vmap(solve))
    first, runs, (obj, its) = run_times(lambda: fn(jnp.asarray(r), jnp.asarray(x0)), repeats)
    return first, runs, np.asarray(its), np.asarray(obj), True


def row(name, solver, B, first, runs, its, cost, ok):
    wall = statistics.median(runs)
    return {"problem": name, "solver": solver, "B": B, "compile_s": first - wall,
            "wall_s": wall, "per_path_ms": 1e3 * wall / B,
            "per_iteration_ms": 1e3 * wall / max(int(its.max()), 1),
            "iterations_mean": float(its.mean()), "iterations_max": int(its.max()),
            "cost_mean": float(cost.mean()), "all_converged": ok, "_cost": cost}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/ilqt_vs_trajax.json")
    ap.add_argument("--batches", default="1,256")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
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
            mine = row(name, "lqt.ilqt", B, *run_ilqt(step, W, r, x0, m, repeats))
            rows.append(mine)
            if trajax_opt is not None:
                peer = row(name, "trajax.ilqr", B, *run_trajax(step, W, r, x0, m, repeats))
                rel = float(np.max(np.abs(mine["_cost"] - peer["_cost"]) / peer["_cost"]))
                mine["max_rel_cost_diff"] = peer["max_rel_cost_diff"] = rel
                mine["lqt_lower_cost_paths"] = int(np.sum(mine["_cost"] < peer["_cost"]))
                mine["speedup_per_path"] = peer["wall_s"] / mine["wall_s"]
                rows.append(peer)
    for r in rows:
        r.pop("_cost")
    cols = ("problem", "solver", "B", "iterations_mean", "iterations_max", "per_iteration_ms",
            "per_path_ms", "wall_s", "compile_s", "cost_mean", "max_rel_cost_diff")
    print(" | ".join(cols))
    for r in rows:
        print(" | ".join(f"{r.get(c, '-'):.4g}" if isinstance(r.get(c), float) else
                         str(r.get(c, "-")) for c in cols))
    save_json(Path(args.out), {"machine": machine_info(), "N": N, "dt": DT,
                               "trajax": trajax_opt is not None, "rows": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
