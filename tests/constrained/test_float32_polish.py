"""float32 polishing on long horizons (issue 19): the long fuzz profile's draw double
integrator, 2 axes, N = 2000, float32, seed 4 stopped 3 of its 5 feasible paths at max_iter
(the dual residual 1.4-20x its tolerance, the ADMM frozen at a float32 fixed point). Cause: the
float32 Riccati solves of polishing (and of the ADMM's w-step) leave a gradient error that
grows with the horizon (on the optimum's own active set: 0.016, 0.26, 0.96 and 17x the dual
tolerance at N = 250, 500, 1000, 2000), while the float64 optimum rounded to float32 meets the
rule with a 20x margin. Fix: one step of iterative refinement of each polishing solve in
float32 (``polish._correct``). Oracles: the dense QP (tests/dense_qp.py) for the active set,
the stopping rule recomputed in float64 by the fuzz suite's ``classify``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_fuzz_limits as fuzz
from dense_qp import qp_matrices, solve_qp

from lqtjax import constrained as C
from lqtjax.constrained import iteration, polish
from lqtjax.constrained.admm import _bounds, _prepare, _rhos
from lqtjax.constrained.factor import _factor

DRAW = {"plant": "double", "axes": 2, "dtype": "float32", "seed": 4}


def _draw(monkeypatch, N):
    """The seed-4 draw as the long profile makes it (6 paths, its starts)."""
    monkeypatch.setattr(fuzz, "BATCH", 6)
    monkeypatch.setattr(fuzz, "STARTS", ("origin", "rest", "rest", "outside"))
    return {**DRAW, "N": N}


def _active_set(lim, r, x0):
    """Path 0's multiplier signs (scaled rows of the 1-axis problem) from the dense QP's optimum:
    +1 at an upper bound, -1 at a lower one (to 1e-6 of the bound), 0 off them."""
    sys1 = fuzz._plant("double", 1, jnp.float64)
    lim1 = fuzz._limits(sys1, "double", lim)
    x, u = solve_qp(qp_matrices(sys1, fuzz.W, r, x0, fuzz.DT, lim1))
    Cx, Cu, lo, hi = (np.asarray(a, float) for a in lim1)
    z = x[:-1] @ Cx.T + u @ Cu.T
    zN = Cx[:1] @ x[-1]  # the velocity row at k = N (Cu = 0)

    def sign(z, lo, hi):
        return np.where(z >= hi - 1e-6 * hi, 1.0, np.where(z <= lo + 1e-6 * abs(lo), -1.0, 0.0))

    return sign(z, lo, hi), sign(zN, lo[:1], hi[:1])


@jax.jit
def _candidate_ratios(arrays, dt, y, yN):
    """The float32 polishing candidate from the signs ``y, yN`` with 0 and 1 refinement steps:
    ``(dual / its tolerance, status)`` each."""
    pr = arrays
    s, N = C.DEFAULT_SETTINGS, pr.r.shape[1] - 1
    rho, rhoN = _rhos(pr.system, pr.W, pr.rows, dt, s, N)
    f = _factor(pr.system, pr.W, pr.rows, rho, rhoN, dt, N)
    b = [a[0] for a in _bounds(pr.rows)]
    rows = pr.rows._replace(lo=b[0], hi=b[1], loN=b[2], hiN=b[3])
    D, r = pr.system.D, pr.r[0]
    ref = (-dt * r[:-1] @ (D.T @ pr.W.Q).T, -D.T @ pr.W.S @ r[-1], pr.x0[0], pr.tgtN[0])
    mid = s.rho_ladder // 2
    sigma = 0.03 / np.sqrt(np.finfo(np.float32).eps)  # the float32 cap
    warm = C.WarmStart(jnp.zeros_like(y), y, jnp.zeros_like(yN), yN, jnp.asarray(mid))
    out = []
    for correct in (0, 1):
        cand = polish.polish(f, rows, pr.W, D, dt, ref, warm, rho[mid] / s.rho,
                             rhoN[mid] / s.rho, sigma, iteration.CAPPED_REFINE,
                             s.polish_passes, correct)
        _, dual, st, _, sc = iteration._check(f, rows, pr.W, D, dt, s, r, cand.warm, cand.warm,
                                              cand.x, cand.u, cand.zt, cand.ztN)
        out.append((dual / (s.eps_dual * sc[1]), st))
    return out


def test_one_refinement_step_removes_the_float32_solve_error(monkeypatch):
    """N = 250, the smallest horizon where the error shows clearly (axis 1 of path 0 of the
    draw): on the dense QP's active set, the float32 candidate's dual residual falls at least
    5x with the refinement step (measured 0.016 -> 0.002 of the tolerance on the worse axis)
    and the candidate meets the stopping rule."""
    N = 250
    lim, r, x0, _, kinds = fuzz.make(_draw(monkeypatch, N))
    assert kinds[0] == "rest"
    y, yN = _active_set(lim, r[0][:, 1:], x0[0][[1, 3]])
    assert np.sum(y != 0) > 10  # the acceleration limit binds on this axis
    pr = _prepare(fuzz._plant("double", 1, jnp.float32), fuzz.W,
                  jnp.asarray(r[0][None, :, 1:], jnp.float32), fuzz.DT,
                  fuzz._limits(fuzz._plant("double", 1, jnp.float32), "double", lim),
                  jnp.asarray(x0[0][[1, 3]], jnp.float32), None)
    with jax.default_matmul_precision("highest"):
        (d0, _), (d1, st1) = _candidate_ratios(pr._replace(batch=None, dtype=None),
                                                 jnp.asarray(fuzz.DT, jnp.float32),
                                                 jnp.asarray(y, jnp.float32),
                                                 jnp.asarray(yN, jnp.float32))
    assert int(st1) == C.SOLVED, (float(d0), float(d1))
    assert float(d1) <= float(d0) / 5, (float(d0), float(d1))


@pytest.mark.long
def test_the_long_fuzz_counterexample_converges(monkeypatch):
    """The draw itself (N = 2000, float32, default settings): every path of a feasible QP stops
    SOLVED (was: 3 of 5 at max_iter), each honest by the fuzz suite's classify (the residuals
    of path 0 recomputed in float64 against the stopping rule)."""
    recs = fuzz.run_draw(_draw(monkeypatch, 2000))
    for rec in recs:
        assert rec["class"] not in fuzz.BAD, rec
        if rec["start"] != "outside":
            assert rec["status"] == C.SOLVED and rec["feasible"], rec
    assert recs[0]["dual_ratio"] <= 1.0, recs[0]
