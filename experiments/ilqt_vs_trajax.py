"""``lqt.ilqt`` beside trajax's ``ilqr`` on the same nonlinear tracking problems (issue 21 item 4).

Problems (``lqtjax.plants.nonlinear``, RK4, dt = 0.05 s, N = 60 steps, float64, u_init = 0):

- pendulum: ``x = (theta, omega)``, references ``theta_r = a sin(pi t / T + phase)``, ``a`` in
  [0.5, 2.5] rad, Q = diag(10, 0.1), P = 0.01, S = diag(100, 1);
- 2-link arm (vertical plane): from hanging down to a random joint target along a smoothstep,
  Q = diag(100, 100, 0.1, 0.1), P = 0.01, S = diag(1000, 1000, 1, 1);
- ``mjx_arm``: the MJX 2-link arm driven by joint torques (``lqtjax.mjx.ilqt.torque_step``:
  ``mjx.step`` at its 1 ms, the torque held over a 10 ms plan step, N = 60), tracking held-out
  joint waypoint paths (``experiments/ilqt_mjx.py``'s: 3 waypoints in a 0.8 rad box about (0.3,
  1.2) rad, 1.5 rad/s), ``y = q``, ``Q = 0.01 1e5``, ``P = 0.01 P_tau`` (``ilqt_mjx.py``'s
  torque weight), no end weight; both solvers start from the inverse dynamics of the
  computed-torque LQT plan (``lqtjax.mjx.ilqt.warm_start``), the rest as above.

The same cost for both: ``1/2 sum_{k<N} (e_k'Q e_k + u_k'P u_k) + 1/2 e_N'S e_N``, ``e_k = D
x_k - r_k`` (trajax's ``cost(x, u, t)``, with its terminal term at t = N; the step as trajax's
``dynamics(x, u, t)``). ``lqt.ilqt`` runs with its default settings;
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

Each (problem, B) group runs in its own subprocess under ``--timeout`` s or what is left of
``--budget`` s, whichever is less (a compile that runs for minutes costs that group only; it is
recorded as timed out, with its progress), B = 1 of every problem first, then the JAX problems
by B, the MJX arm's larger batches last, and the JSON is rewritten after each (``complete:
false`` until the end). Float64
(x64), ``jax_default_matmul_precision = "highest"`` (no TF32 on a GPU, for trajax too; lqt.ilqt
sets it itself).

Usage::

    PYTHONPATH=.:/path/to/trajax-src python experiments/ilqt_vs_trajax.py \\
        [--out results/ilqt_vs_trajax.json] [--problems pendulum,arm,mjx_arm]
        [--batches 1,256] [--repeats 3] [--budget 450] [--timeout 240] [--quick]
        [--vmap-rows]

On a GPU: ``--batches 1,256,4096``. ``--quick``: B = 1 and 4, one repeat (for testing).
``--vmap-rows``: also ``lqt.ilqt`` of one path ``jax.vmap``-ed over the batch
(``jax.jit(jax.vmap(...))``, the batch-first layout that ``lqt.ilqt`` used for a batch before
its batched iteration), to compare the two in one run.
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

import numpy as np

HERE = Path(__file__).resolve().parent
DT, N = 0.05, 60
PERIOD = 0.01  # mjx_arm: the plan step (10 mjx.steps of 1 ms)
# jax, jnp, lqt and trajax_opt are imported by the worker (:func:`worker`): the parent process
# imports no jax, which on a GPU would take the device's memory from the workers
trajax_opt = None


def pendulum(B, rng):
    t = np.linspace(0, 1, N + 1)
    a, ph = rng.uniform(0.5, 2.5, (B, 1)), rng.uniform(0, 0.5, (B, 1))
    r = np.stack([a * np.sin(np.pi * t + ph), a * np.pi * np.cos(np.pi * t + ph)], -1)
    W = lqt.Weights(Q=np.diag([10.0, 0.1]), P=0.01, S=np.diag([100.0, 1.0]))
    return lqt.nonlinear.pendulum(DT), W, r, r[:, 0] * 0, np.zeros((B, N, 1)), None


def arm(B, rng):
    t = np.linspace(0, 1, N + 1)[None, :, None]
    s, ds = 3 * t ** 2 - 2 * t ** 3, 6 * t - 6 * t ** 2  # smoothstep and its rate (T = 1 s)
    start = np.array([-np.pi / 2, 0.0])
    goal = start + rng.uniform([0.5, -1.0], [2.0, 1.5], (B, 2))[:, None]
    q, dq = start + s * (goal - start), ds * (goal - start)
    r = np.concatenate([q, dq], -1)
    W = lqt.Weights(Q=np.diag([100.0, 100.0, 0.1, 0.1]), P=0.01,
                    S=np.diag([1000.0, 1000.0, 1.0, 1.0]))
    return lqt.nonlinear.two_link_arm(DT), W, r, r[:, 0], np.zeros((B, N, 2)), None


def mjx_arm(B, rng):
    """The MJX 2-link arm under torques (module docstring); ``rng`` seeds the paths."""
    from lqtjax.mjx import control as mc
    from lqtjax.mjx import ilqt as mi
    from lqtjax.mjx import plants as mp
    from lqtjax.mjx import torque_limits as TL

    plant = mp.computed_torque_plant("two_link", site=None)
    center, q_ct = jnp.asarray([0.3, 1.2]), 1e5
    ref = lqt.references.random_waypoint_paths(
        jax.random.key(int(rng.integers(2**31))), B, 3, 2, PERIOD, N, speed=1.5, extent=0.8,
        center=center)
    x0 = jnp.concatenate([ref[:, 0], jnp.zeros_like(ref[:, 0])], -1)
    sol = lqt.solve(mc.tracking_system(plant), lqt.Weights(Q=q_ct, P=1.0), ref, PERIOD, x0,
                    method="discrete")
    tau0 = mi.warm_start(plant, sol.x, sol.u)
    Minv = np.linalg.inv(np.asarray(TL.mass_and_bias(plant, center, jnp.zeros(2))[0]))
    W = lqt.Weights(Q=PERIOD * q_ct * np.eye(2), P=PERIOD * Minv.T @ Minv, S=None)
    return (mi.torque_step(plant, PERIOD), W, np.asarray(ref), np.asarray(x0),
            np.asarray(tau0), np.asarray(mi.joint_output(plant)))


PROBLEMS = {"pendulum": pendulum, "arm": arm, "mjx_arm": mjx_arm}


def ilqt_solve(step, W, r, x0, u0, D, vmapped=False):
    """``(solve, read)``: a call of ``lqt.ilqt`` on the batch (``u0 (B, N, m)`` per path, ``D``
    the output matrix or None), and ``read(out) -> (iterations, cost, all converged)``."""
    W = lqt.Weights(*(None if w is None else jnp.asarray(w) for w in W))
    D = None if D is None else jnp.asarray(D)
    fn = jax.jit(lambda r, x0, u0: lqt.ilqt(step, W, r, x0, u0, output=D))
    if vmapped:  # one path per call, vmap-ed: the batch-first layout of lqtjax <= issue 21.3
        fn = jax.jit(jax.vmap(lambda r, x0, u0: lqt.ilqt(step, W, r, x0, u0, output=D)))
    r, x0, u0 = jnp.asarray(r), jnp.asarray(x0), jnp.asarray(u0)
    solve = lambda: fn(r, x0, u0)  # noqa: E731

    def read(sol):
        ok = np.asarray(sol.status) == lqt.core.ilqt.CONVERGED
        return np.asarray(sol.iterations), np.asarray(sol.cost), bool(ok.all())

    return solve, read


def trajax_solve(step, W, r, x0, u0, D):
    """As :func:`ilqt_solve` for trajax's ``ilqr`` under ``jax.jit(jax.vmap(...))``."""
    n, (N, m), p = x0.shape[-1], u0.shape[-2:], r.shape[-1]
    D = jnp.eye(n) if D is None else jnp.asarray(D)
    Q, P = (jnp.asarray(w if np.ndim(w) == 2 else np.diag(np.broadcast_to(w, (k,))))
            for w, k in ((W.Q, p), (W.P, m)))  # a scalar, (k,) or (k, k), as lqt.Weights
    S = jnp.zeros((p, p)) if W.S is None else jnp.asarray(W.S)

    def solve(r, x0, u0):
        def cost(x, u, t):
            e = D @ x - r[t]
            return 0.5 * jnp.where(t == N, e @ S @ e, e @ Q @ e + u @ P @ u)

        out = trajax_opt.ilqr(cost, lambda x, u, t: step(x, u), x0, u0,
                              maxiter=100, grad_norm_threshold=1e-8)
        return out[2], out[6]  # obj, iteration

    fn = jax.jit(jax.vmap(solve))
    r, x0, u0 = jnp.asarray(r), jnp.asarray(x0), jnp.asarray(u0)
    return (lambda: fn(r, x0, u0)), (lambda out: (np.asarray(out[1]), np.asarray(out[0]), True))


def in_turn(solves: dict, repeats: int) -> dict:
    """``{name: (first_s, runs_s, out)}``: each solve's first call (it compiles), then
    ``repeats`` rounds that call every solve once in turn, each call waited for, so that a
    change in the shared machine's load falls on all of them alike."""
    first, runs, outs = {}, {k: [] for k in solves}, {}
    for k, fn in solves.items():
        start = time.perf_counter()
        outs[k] = jax.block_until_ready(fn())
        first[k] = time.perf_counter() - start
        print(f"[{time.strftime('%H:%M:%S')}] {k}: first call {first[k]:.1f} s", file=sys.stderr,
              flush=True)  # progress: what a timed-out group got through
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


def group(name, B, repeats, vmap_rows):
    """The rows of one problem and batch (in a worker process)."""
    step, W, r, x0, u0, D = PROBLEMS[name](B, np.random.default_rng(B))
    solvers = {"lqt.ilqt": ilqt_solve(step, W, r, x0, u0, D)}
    if vmap_rows and B > 1:
        solvers["lqt.ilqt vmap"] = ilqt_solve(step, W, r, x0, u0, D, vmapped=True)
    if trajax_opt is not None:
        solvers["trajax.ilqr"] = trajax_solve(step, W, r, x0, u0, D)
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
    if peer is not None:
        peer["max_rel_cost_diff"] = mine["max_rel_cost_diff"]
    for r in got.values():
        r.pop("_cost")
        r.update(N=int(u0.shape[-2]))
    return list(got.values())


def worker(job: str, repeats: int, vmap_rows: bool):
    """Run one group in this process; its rows as JSON on the last line of stdout."""
    global jax, jnp, lqt, trajax_opt
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_default_matmul_precision", "highest")
    import jax.numpy as jnp

    sys.path[:0] = [str(HERE), str(HERE.parent)]
    from bench_solve import machine_info

    import lqtjax as lqt

    try:
        from trajax import optimizers as trajax_opt
    except ImportError:
        print("trajax not importable (put google/trajax's source on PYTHONPATH): its rows "
              "are skipped", file=sys.stderr)
    name, B = json.loads(job)
    rows = group(name, B, repeats, vmap_rows)
    print(json.dumps({"rows": rows, "machine": machine_info(), "trajax": trajax_opt is not None}))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/ilqt_vs_trajax.json")
    ap.add_argument("--problems", default="pendulum,arm,mjx_arm")
    ap.add_argument("--batches", default="1,256")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--budget", type=float, default=450.0,
                    help="seconds for the whole run; each group gets what is left")
    ap.add_argument("--timeout", type=float, default=240.0,
                    help="seconds for one problem and batch (compile included)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--vmap-rows", action="store_true",
                    help="also time lqt.ilqt vmap-ed over single paths (the batch-first layout "
                         "before the batched iteration) at B > 1")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    batches = [1, 4] if args.quick else [int(b) for b in args.batches.split(",")]
    repeats = 1 if args.quick else args.repeats
    if args.worker:
        return worker(args.worker, repeats, args.vmap_rows)
    problems = args.problems.split(",")
    if bad := [p for p in problems if p not in PROBLEMS]:
        ap.error(f"--problems: unknown {bad}, choose from {sorted(PROBLEMS)}")
    start, rows, skipped = time.perf_counter(), [], []
    report = {"N": N, "dt": DT, "mjx_period": PERIOD, "rows": rows, "skipped": skipped,
              "complete": False}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(HERE.parent), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    # B = 1 of every problem first, then the JAX problems by B, the MJX arm's batches last
    # (trajax's vmap-ed MJX iteration is the slowest group: 73 s a call at B = 32 on a CPU)
    jobs = sorted(((name, B) for B in batches for name in problems),
                  key=lambda j: (j[1] > 1 and j[0] == "mjx_arm", j[1]))
    for name, B in jobs:
        left = min(args.budget - (time.perf_counter() - start), args.timeout)
        if left < 10:
            skipped.append({"problem": name, "B": B, "why": "out of budget"})
            continue
        cmd = [sys.executable, __file__, "--worker", json.dumps([name, B]), "--repeats",
               str(repeats)] + (["--vmap-rows"] if args.vmap_rows else [])
        t = time.perf_counter()
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, env=env,
                                  timeout=left)
        except subprocess.TimeoutExpired as err:
            tail = err.stderr.decode() if isinstance(err.stderr, bytes) else err.stderr
            skipped.append({"problem": name, "B": B, "progress": (tail or "")[-600:],
                            "why": f"did not finish in {left:.0f} s"})
            print(f"{name} B = {B}: timed out after {left:.0f} s", flush=True)
        else:
            if done.returncode != 0:
                skipped.append({"problem": name, "B": B, "why": done.stderr[-1500:]})
                print(f"{name} B = {B}: failed\n{done.stderr[-1500:]}", flush=True)
            else:
                sys.stderr.write(done.stderr[-400:])
                res = json.loads(done.stdout.strip().splitlines()[-1])
                report.update(machine=res["machine"], trajax=res["trajax"])
                for r in res["rows"]:
                    r["group_wall_s"] = time.perf_counter() - t
                rows.extend(res["rows"])
                print_rows(res["rows"])
        out.write_text(json.dumps(report, indent=1))
    report.update(complete=True, wall_s=time.perf_counter() - start)
    out.write_text(json.dumps(report, indent=1))
    print(f"wrote {out} in {report['wall_s']:.0f} s")


COLS = ("problem", "solver", "B", "iterations_mean", "iterations_max", "per_iteration_ms",
        "per_path_ms", "wall_s", "compile_s", "cost_mean", "max_rel_cost_diff",
        "speedup_per_path")


def print_rows(rows):
    for r in rows:
        print(" | ".join(f"{r.get(c, '-'):.4g}" if isinstance(r.get(c), float) else
                         str(r.get(c, "-")) for c in COLS), flush=True)


if __name__ == "__main__":
    main()
