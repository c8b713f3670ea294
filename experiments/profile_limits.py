"""Where a (batched) ``time_scale`` spends its time: probes x (factorisation + ADMM + polishing).

The 6-joint case of ``limits_vs_peers.py`` (triple integrator per joint, |v| 2, |a| 6, |j| 60,
4 random waypoints, path speed vmax, ``dt = 0.02``, ``Weights(Q=1e4, P=1e-2)``, its ``SETTINGS``,
polyline deviation <= 0.05, ``steps`` bisection halvings). ``time_scale``'s former search
(``compact=False``: ``steps + 2`` probes in one ``vmap``) is replayed probe by probe on the
host (the same calls as :func:`lqtjax.constrained.timing._scaled`, one jitted batched probe per
step), which shows per probe the wall time, the ADMM iterations per
path (mean and max: under ``vmap`` a ``while_loop`` runs until its slowest lane) and the
statuses; the replay's factors are checked against ``time_scale``'s. Then the parts of one
probe are timed alone: the per-path factorisation (``_rhos`` + ``_factor`` at ``s dt``: a
ladder of Riccati passes), one ADMM iteration (polishing off, tolerances 0, a fixed count) and
one polishing attempt (the same with an attempt every 10 iterations, minus the former).

    python experiments/profile_limits.py [--batch 16] [--steps 4]
        [--out results/profile_limits.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from limits_vs_peers import CASES, SETTINGS, lqtjax_problem  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax import constrained as C  # noqa: E402
from lqtjax.constrained.admm import _bounds, _one_dt, _path_solve, _prepare, _rhos  # noqa: E402
from lqtjax.constrained.factor import _factor  # noqa: E402
from lqtjax.constrained.problem import cold_start  # noqa: E402
from lqtjax.constrained.timing import _deviation_ok, _found  # noqa: E402

W8 = lqt.Weights(Q=1e4, P=1e-2)


@partial(jax.jit, static_argnames=("settings",))
def _probe(system, W, rows, dt, r, x0, tgt, warm, bounds, md, sc, settings):
    def one(r, x0, tgt, w, b, sc):
        out, viol = _one_dt(system, W, rows, dt * sc, settings, r, x0, tgt, w, b)
        ok = _found(out.status, viol) & _deviation_ok(out.x @ system.D.T, r, md, True)
        return out.warm, out.it, out.status, out.polished, ok

    return jax.vmap(one)(r, x0, tgt, warm, bounds, sc)


@partial(jax.jit, static_argnames=("settings",))
def _setup(system, W, rows, dt, sc, settings):
    N = rows.lo.shape[1]

    def one(sc):
        rho, rhoN = _rhos(system, W, rows, dt * sc, settings, N)
        f = _factor(system, W, rows, rho, rhoN, dt * sc, N)
        return jnp.sum(f.K) + jnp.sum(f.Hinv)

    return jax.vmap(one)(sc)


@partial(jax.jit, static_argnames=("settings",))
def _iterate(system, W, rows, dt, r, x0, tgt, warm, bounds, sc, settings):
    """The ADMM (and polishing) alone on factorisations made outside the timed call."""
    N = rows.lo.shape[1]

    def one(r, x0, tgt, w, b, sc):
        rho, rhoN = _rhos(system, W, rows, dt * sc, settings, N)
        f = _factor(system, W, rows, rho, rhoN, dt * sc, N)
        out, _ = _path_solve(f, rows, W, system.D, dt * sc, settings, r, x0, tgt, w, b)
        return out.it

    return jax.vmap(one)(r, x0, tgt, warm, bounds, sc)


def _time(fn, repeats=2):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return out, min(runs), first


def replay(pr, dt, md, s_max, steps, settings):
    """time_scale's bisection probe by probe; returns the factors and a row per probe."""
    B = pr.r.shape[0]
    args = (pr.system, pr.W, pr.rows, jnp.asarray(dt, pr.dtype), pr.r, pr.x0, pr.tgtN)
    b = _bounds(pr.rows)
    w0 = cold_start(pr.rows, B, pr.r.shape[1] - 1, pr.dtype, settings)
    mdv = jnp.asarray(md, pr.dtype)
    rows = []

    def probe(name, sc, warm):
        fn = lambda: _probe(*args, warm, b, mdv, sc, settings)  # noqa: E731
        out, t, first = _time(fn, 1)
        wout, it, st, pol, ok = out
        it = np.asarray(it)
        rows.append(dict(probe=name, s_mean=float(jnp.mean(sc)), seconds=t, first_call_s=first,
                         it_mean=float(it.mean()), it_max=int(it.max()),
                         lane_use=float(it.mean() / max(it.max(), 1)),
                         solved=int(np.sum(np.asarray(st) == C.SOLVED)),
                         max_iter=int(np.sum(np.asarray(st) == C.MAX_ITER)),
                         infeasible=int(np.sum(np.asarray(st) == C.PRIMAL_INFEASIBLE)),
                         polished=int(np.sum(np.asarray(pol))), feasible=int(np.sum(ok))))
        return wout, ok

    one = jnp.ones((B,), pr.dtype)
    _, ok1 = probe("s=1", one, w0)
    lo, hi, w = one, s_max * one, w0
    for k in range(steps):
        mid = jnp.sqrt(lo * hi)
        wout, ok = probe(f"bisect {k + 1}", mid, w)
        w = jax.tree.map(lambda a, b_, ok=ok: jnp.where(
            ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, b_), wout, w)
        lo, hi = jnp.where(ok, lo, mid), jnp.where(ok, mid, hi)
    s = jnp.where(ok1, 1.0, hi)
    probe("final", s, w)
    return s, rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--case", default="6joint", choices=tuple(CASES))
    ap.add_argument("--iters", type=int, default=100, help="fixed ADMM iterations per part")
    ap.add_argument("--out", type=Path, default=Path("results/profile_limits.json"))
    a = ap.parse_args(argv)
    spec = CASES[a.case]
    lim, dt, md = {k: spec[k] for k in "vaj"}, 0.02, 0.05
    wps = np.asarray(lqt.references.random_waypoints(jax.random.key(spec["seed"]), a.batch,
                                                     spec["n_wp"], spec["dof"]))
    system, limits, refs, x0 = lqtjax_problem(wps, lim, dt)
    report = {"case": a.case, "batch": a.batch, "N": int(refs.shape[1] - 1), "steps": a.steps}
    # time_scale itself, and the replay
    ts = lambda: C.time_scale(system, W8, refs, dt, limits, x0, max_deviation=md,  # noqa: E731
                              steps=a.steps, deviation="path", settings=SETTINGS,
                              compact=False).scale
    s_ts, t_ts, first_ts = _time(ts, 1)
    pr = _prepare(system, W8, refs, dt, limits, x0, C.arrival(system, refs, 1e-3))
    with jax.default_matmul_precision("highest"):
        s_rep, rows = replay(pr, dt, md, 8.0, a.steps, SETTINGS)
    report.update(time_scale_s=t_ts, time_scale_first_s=first_ts,
                  same_factors=bool(np.allclose(np.asarray(s_rep), np.asarray(s_ts))),
                  factors=np.asarray(s_ts).tolist(), probes=rows)
    print(f"{a.case}, B = {a.batch}, N = {report['N']}: time_scale {t_ts:.2f} s "
          f"({1e3 * t_ts / a.batch:.0f} ms/path; first call {first_ts:.1f} s); replay factors "
          f"equal: {report['same_factors']}")
    print(f"{'probe':10}{'s':>7}{'s/probe':>9}{'it mean':>9}{'it max':>8}{'use':>6}"
          f"{'solved':>7}{'maxit':>6}{'infeas':>7}{'polish':>7}{'feas':>5}")
    for r in rows:
        print(f"{r['probe']:10}{r['s_mean']:7.3f}{r['seconds']:9.3f}{r['it_mean']:9.1f}"
              f"{r['it_max']:8}{r['lane_use']:6.2f}{r['solved']:7}{r['max_iter']:6}"
              f"{r['infeasible']:7}{r['polished']:7}{r['feasible']:5}")
    # the parts of one probe at the found factors
    sc = jnp.asarray(s_ts, pr.dtype)
    dt_ = jnp.asarray(dt, pr.dtype)
    with jax.default_matmul_precision("highest"):
        _, t_setup, _ = _time(lambda: _setup(pr.system, pr.W, pr.rows, dt_, sc, SETTINGS))
        w0 = cold_start(pr.rows, a.batch, report["N"], pr.dtype, SETTINGS)
        fixed = SETTINGS._replace(eps_abs=0.0, eps_rel=0.0, eps_dual=0.0, eps_pinf=0.0,
                                  max_iter=a.iters)
        parts = {}
        for name, s in (("no polish", fixed._replace(polish=False)),
                        ("polish every 10", fixed._replace(polish_start=10, polish_every=10))):
            _, t, _ = _time(lambda s=s: _iterate(pr.system, pr.W, pr.rows, dt_, pr.r, pr.x0,
                                                 pr.tgtN, w0, _bounds(pr.rows), sc, s))
            parts[name] = t
    per_it = (parts["no polish"] - t_setup) / a.iters
    per_attempt = (parts["polish every 10"] - parts["no polish"]) / (a.iters / 10)
    report.update(setup_s=t_setup, admm_iteration_s=per_it, polish_attempt_s=per_attempt,
                  parts_s=parts, iters=a.iters)
    print(f"one probe's parts at B = {a.batch}: factorisation (rho ladder, all paths) "
          f"{1e3 * t_setup:.1f} ms; one ADMM iteration {1e3 * per_it:.2f} ms; one polishing "
          f"attempt (up to {SETTINGS.polish_passes} passes) {1e3 * per_attempt:.1f} ms "
          f"= {per_attempt / max(per_it, 1e-12):.0f} iterations")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
