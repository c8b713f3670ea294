"""float32 polishing on long horizons (issue 19): the dual residual of the polished candidate on
the QP optimum's own active set, with 0, 1 and 2 steps of iterative refinement
(``lqtjax.constrained.polish._correct``), against the horizon N.

The draw of the long fuzz profile that stopped 3 of its 5 feasible paths at max_iter
(``tests/constrained/test_fuzz_limits.py``, ``LQTJAX_FUZZ=long``: double integrator, 2 axes,
float32, seed 4; its data at each N). Per N: the float64 solve at default ``Settings`` (its
polished optimum: the active set and multipliers), then one float32 polishing attempt from
that point (the float32 penalty cap and ``CAPPED_REFINE`` multiplier updates, as
``iteration._polished``) with 0, 1, 2 refinement steps, and the stopping rule's dual residual
of the candidate over its tolerance (``iteration._check``; <= 1 meets it). Also the float64
optimum rounded to float32 and checked in float32: what float32 can attain.

    python experiments/limits_float32_polish.py [--N 250,500,1000,2000] [--seed 4]
        [--out results/limits_float32_polish.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "tests" / "constrained")]
os.environ["LQTJAX_FUZZ"] = "long"  # the long profile's draws (6 paths, its starts)
import test_fuzz_limits as fuzz  # noqa: E402

from lqtjax import constrained as C  # noqa: E402
from lqtjax.constrained import iteration, polish  # noqa: E402
from lqtjax.constrained.admm import _bounds, _prepare, _rhos  # noqa: E402
from lqtjax.constrained.factor import _factor  # noqa: E402

S = C.DEFAULT_SETTINGS


def problem(d, dtype):
    lim, r, x0, _, kinds = fuzz.make(d)
    system = fuzz._plant(d["plant"], d["axes"], dtype)
    limits = fuzz._limits(system, d["plant"], lim)
    return (system, limits, jnp.asarray(r, dtype), jnp.asarray(x0, dtype)), kinds


@partial(jax.jit, static_argnames=("correct",))
def ratios(pr, dt, warm, x_opt, u_opt, correct):
    """Per path: the dual residual over its tolerance of the float32 candidate from ``warm``
    with ``correct`` refinement steps (``correct = -1``: of the point ``warm``, ``x_opt``,
    ``u_opt`` itself, no polish)."""
    N = pr.r.shape[1] - 1
    rho, rhoN = _rhos(pr.system, pr.W, pr.rows, dt, S, N)
    f = _factor(pr.system, pr.W, pr.rows, rho, rhoN, dt, N)
    D = pr.system.D

    def one(r, x0, tgt, lo, hi, loN, hiN, w, x, u):
        rows = pr.rows._replace(lo=lo, hi=hi, loN=loN, hiN=hiN)
        ref = (-dt * r[:-1] @ (D.T @ pr.W.Q).T, -D.T @ pr.W.S @ r[-1], x0, tgt)
        if correct < 0:
            zt, ztN, ww = x[:-1] @ rows.Cx.T + u @ rows.Cu.T, rows.CN @ x[-1] - tgt, w
        else:
            mid = S.rho_ladder // 2
            sigma = min(S.polish_sigma, 0.03 / np.sqrt(np.finfo(r.dtype).eps))
            cand = polish.polish(f, rows, pr.W, D, dt, ref, w, rho[mid] / S.rho,
                                 rhoN[mid] / S.rho, sigma, iteration.CAPPED_REFINE,
                                 S.polish_passes, correct)
            x, u, zt, ztN, ww = cand.x, cand.u, cand.zt, cand.ztN, cand.warm
        _, dual, st, _, sc = iteration._check(f, rows, pr.W, D, dt, S, r, ww, ww, x, u, zt, ztN)
        return dual / (S.eps_dual * sc[1]), st

    return jax.vmap(one)(pr.r, pr.x0, pr.tgtN, *_bounds(pr.rows), warm, x_opt, u_opt)


def _f32(tree):
    return jax.tree.map(lambda a: a.astype(jnp.float32) if a.dtype == jnp.float64 else a, tree)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", default="250,500,1000,2000")
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--out", type=Path, default=Path("results/limits_float32_polish.json"))
    a = ap.parse_args(argv)
    rows = []
    print(f"{'N':>6}{'path':>5}{'start':>8}{'f64 it':>7}{'opt in f32':>11}"
          f"{'0 steps':>9}{'1 step':>9}{'2 steps':>9}", flush=True)
    for N in (int(v) for v in a.N.split(",")):
        d = {"plant": "double", "axes": 2, "N": N, "dtype": "float32", "seed": a.seed}
        t0 = time.perf_counter()
        (sys64, lim64, r64, x64), kinds = problem(d, jnp.float64)
        sol = C.solve_constrained(sys64, fuzz.W, r64, fuzz.DT, lim64, x64)
        (sys32, lim32, r32, x32), _ = problem(d, jnp.float32)
        pr = _prepare(sys32, fuzz.W, r32, fuzz.DT, lim32, x32, None)
        pr = pr._replace(batch=None, dtype=None)
        dt = jnp.asarray(fuzz.DT, jnp.float32)
        with jax.default_matmul_precision("highest"):
            out = {k: ratios(pr, dt, _f32(sol.warm), _f32(sol.x), _f32(sol.u[:, :-1]), k)
                   for k in (-1, 0, 1, 2)}
        for b in range(r64.shape[0]):
            if kinds[b] == "outside":
                continue  # an infeasible QP: no optimum to polish from
            row = dict(N=N, path=b, start=kinds[b], f64_iterations=int(sol.iterations[b]),
                       f64_polished=bool(sol.polished[b]),
                       **{f"dual_over_tol_{k}": float(out[k][0][b]) for k in out},
                       **{f"status_{k}": int(out[k][1][b]) for k in out})
            rows.append(row)
            print(f"{N:6}{b:5}{kinds[b]:>8}{row['f64_iterations']:7}"
                  f"{row['dual_over_tol_-1']:11.3f}{row['dual_over_tol_0']:9.3f}"
                  f"{row['dual_over_tol_1']:9.3f}{row['dual_over_tol_2']:9.3f}", flush=True)
        print(f"  N = {N}: {time.perf_counter() - t0:.1f} s", flush=True)
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(dict(rows=rows, args=vars(a), jax=jax.__version__),
                                    indent=1, default=str))


if __name__ == "__main__":
    main()
