"""Solution polishing (lqtjax.constrained.polish) against the dense QP of test_constrained
(an interior point method in numpy): polished paths equal its optimum; a wrong active set, an
infeasible path and an unconverged one are never passed as solved."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dense_qp import tracking_cost
from test_constrained import _dense_qp, _sine_case, full

import lqtjax as lqt
from lqtjax import constrained as C
from lqtjax.constrained import admm, polish
from lqtjax.paths.references import random_waypoint_paths

EARLY = C.Settings(polish_start=10, polish_every=10)  # attempts from the first check on


def _terminal(target, tol):
    """A terminal row on the position, ``|x_N[0] - target| <= tol`` (one shape for every test
    here: one compile)."""
    return C.Terminal(jnp.array([[1.0, 0.0]]), jnp.array([target]), jnp.array([-tol]),
                      jnp.array([tol]))


def _internals(system, W, ref, dt, limits, terminal, settings=C.DEFAULT_SETTINGS):
    """One path's ADMM data (the shared factor, rows, linear terms) as _path_solve sees it."""
    pr = admm._prepare(system, W, ref[None], dt, limits, None, terminal)
    return _arrays(pr[:6], jnp.asarray(dt, pr.dtype), settings)


@partial(jax.jit, static_argnames=("settings",))
def _arrays(arrays, dt_, settings):
    pr = admm._Prepared(*arrays, None, None)
    N = pr.r.shape[1] - 1
    rho, rhoN = admm._rhos(pr.system, pr.W, pr.rows, dt_, settings, N)
    f = admm._factor(pr.system, pr.W, pr.rows, rho, rhoN, dt_, N)
    b = [a[0] for a in admm._bounds(pr.rows)]
    rows = pr.rows._replace(lo=b[0], hi=b[1], loN=b[2], hiN=b[3])
    D, r = pr.system.D, pr.r[0]
    ref_ = (-dt_ * r[:-1] @ (D.T @ pr.W.Q).T, -D.T @ pr.W.S @ r[-1], pr.x0[0], pr.tgtN[0])
    mid = settings.rho_ladder // 2
    return f, rows, pr.W, D, dt_, r, ref_, rho[mid] / settings.rho, rhoN[mid] / settings.rho


@partial(jax.jit, static_argnames=("sigma", "refine"))
def _polish_and_check(data, warm, passes, sigma=1e6, refine=3):
    """The polished candidate from ``warm`` and the stopping rule's status of it."""
    f, rows, W, D, dt, r, ref, unit, unitN = data
    cand = polish.polish(f, rows, W, D, dt, ref, warm, unit, unitN, sigma, refine, passes)
    _, _, st, _, _ = admm._check(f, rows, W, D, dt, C.DEFAULT_SETTINGS, r, cand.warm,
                                 cand.warm, cand.x, cand.u, cand.zt, cand.ztN)
    return cand, st


@pytest.fixture(scope="module")
def sine():
    system, W, ref, dt, limits = _sine_case()
    term = _terminal(float(ref[-1, 0]), 1.0)  # loose: inactive at the optimum
    x, u = _dense_qp(system, W, np.asarray(ref), np.zeros(2), dt, limits, term)
    sol = C.solve_constrained(system, W, ref, dt, limits, terminal=term, settings=EARLY)
    return system, W, ref, dt, limits, x, u, sol, term


def test_polished_solution_equals_the_dense_qp(sine):
    """Polished at the first attempt, the path is the QP optimum to rounding (the ADMM iterate
    at the default tolerances is only within about 1e-3 of it)."""
    system, W, ref, dt, limits, x, u, sol, term = sine
    assert bool(sol.polished) and int(sol.status) == C.SOLVED and bool(sol.feasible)
    np.testing.assert_allclose(sol.u[:-1], u, atol=1e-7 * np.abs(u).max())
    np.testing.assert_allclose(sol.x, x, atol=1e-7 * np.abs(x).max())
    assert float(sol.violation) <= 1e-9
    # the polished (z, y) warm-starts the ADMM: it stops at its first check, by its own test
    again = C.solve_constrained(system, W, ref, dt, limits, terminal=term, warm_start=sol.warm,
                                settings=EARLY._replace(polish_warm=None))
    assert int(again.iterations) == EARLY.check_every and int(again.status) == C.SOLVED
    assert not bool(again.polished)
    np.testing.assert_allclose(again.u[:-1], u, atol=1e-6 * np.abs(u).max())
    # with polish_warm = 0 its active set is polished first: no ADMM iteration
    first = C.solve_constrained(system, W, ref, dt, limits, terminal=term, warm_start=sol.warm,
                                settings=EARLY._replace(polish_warm=0))
    assert int(first.iterations) == 0 and int(first.status) == C.SOLVED
    assert bool(first.polished) and bool(first.feasible)
    np.testing.assert_allclose(first.u[:-1], u, atol=1e-7 * np.abs(u).max())


def test_a_wrong_active_set_is_rejected(sine):
    """From the optimum's multipliers one polish pass verifies; with a row marked active that
    is inactive at the optimum (and no active-set correction) the candidate fails the stopping
    rule; the active-set passes correct it back to the optimum."""
    system, W, ref, dt, limits, x, u, sol, term = sine
    w = jax.tree.map(lambda a: a[None][0], sol.warm)  # the polished optimum's (z, y)
    data = _internals(system, W, ref, dt, limits, term)
    cand, st = _polish_and_check(data, w, passes=1)
    assert int(st) == C.SOLVED
    np.testing.assert_allclose(cand.u, u, atol=1e-7 * np.abs(u).max())
    # velocity row (0) far inside its bound at some step k >= 1 (at k = 0 it is fixed by x0):
    # mark it upper-active
    v = np.abs(x[:-1, 1])
    k = 1 + int(np.argmin(v[1:]))
    assert v[k] < 0.5 * 0.5 and float(w.y[k, 0]) == 0.0
    wrong = w._replace(y=w.y.at[k, 0].set(1.0))
    cand, st = _polish_and_check(data, wrong, passes=1)
    assert int(st) != C.SOLVED
    assert abs(float(cand.zt[k, 0]) - 1.0) < 1e-4  # the candidate held the row at its bound
    cand, st = _polish_and_check(data, wrong, passes=5)
    assert int(st) == C.SOLVED
    np.testing.assert_allclose(cand.u, u, atol=1e-7 * np.abs(u).max())


def test_polishing_keeps_an_infeasible_path_infeasible(sine):
    """A terminal row that cannot be met (x_N = 10 at |v| <= 0.5 in 1.4 s): the certificate
    stops it PRIMAL_INFEASIBLE, never polished, never feasible."""
    system, W, ref, dt, limits = sine[:5]
    term = _terminal(10.0, 1e-3)
    sol = C.solve_constrained(system, W, ref, dt, limits, terminal=term, settings=EARLY)
    assert int(sol.status) == C.PRIMAL_INFEASIBLE and not bool(sol.feasible)
    assert not bool(sol.polished) and int(sol.reason) == C.INFEASIBLE


def test_bad_polish_settings(sine):
    system, W, ref, dt, limits = sine[:5]
    for bad, match in ((dict(polish_start=15), "polish_start"), (dict(polish_every=0),
                                                                 "polish_every"),
                       (dict(polish_sigma=0.0), "polish_sigma"),
                       (dict(polish_passes=0), "polish_passes"),
                       (dict(polish_refine=-1), "polish_refine")):
        with pytest.raises(ValueError, match=match):
            C.solve_constrained(system, W, ref, dt, limits, settings=C.Settings(**bad))


@full  # three float32 compiles
def test_float32_candidate_is_refined_onto_its_bounds():
    """Issue 19's float32 tail (triple integrator, 2 axes, 2x vmax, N = 100: path 15 of
    experiments/limits_convergence.py's family, 700 iterations): with the penalty capped at
    ~87 the candidate's active final rows (k = N, nearly parallel to the stage rows at N - 1)
    stayed 5x the primal tolerance off their bounds after polish_refine = 3 multiplier updates,
    so every attempt failed. From the ADMM point after 200 iterations, polishing with
    admm.CAPPED_REFINE updates per factorisation (what float32 now gets) meets the stopping
    rule; the default solve stops polished on the dense QP's optimum (cost within 3e-3)."""
    system = lqt.systems.triple_integrator(2, dtype=jnp.float32)
    limits = C.derivative_limits(system, vmax=0.8, amax=3.0, jmax=20.0)
    ref = random_waypoint_paths(jax.random.PRNGKey(2100), 32, 5, 2, 0.01, 100, speed=1.6,
                                extent=1.0, dtype=jnp.float32)[15]
    W = lqt.Weights(Q=1e4, P=1.0)
    admm_only = C.solve_constrained(system, W, ref[None], 0.01, limits,
                                    settings=C.Settings(polish=False, max_iter=200))
    data = _internals(system, W, ref, 0.01, limits, None)
    w = jax.tree.map(lambda a: a[0], admm_only.warm)
    sigma = 0.03 / float(np.sqrt(np.finfo(np.float32).eps))  # the float32 cap of _polished
    _, st = _polish_and_check(data, w, 10, sigma=sigma)
    assert int(st) != C.SOLVED
    _, st = _polish_and_check(data, w, 10, sigma=sigma, refine=admm.CAPPED_REFINE)
    assert int(st) == C.SOLVED
    sol = C.solve_constrained(system, W, ref[None], 0.01, limits)
    assert bool(sol.polished[0]) and bool(sol.feasible[0]) and int(sol.iterations[0]) <= 300
    sys64 = lqt.LinearSystem(*(jnp.asarray(a, jnp.float64) for a in system))
    lim64 = C.Limits(*(jnp.asarray(a, jnp.float64) for a in limits))
    r64 = np.asarray(ref, float)
    _, u = _dense_qp(sys64, W, r64, np.zeros(6), 0.01, lim64)
    c_qp = tracking_cost(sys64, W, r64, np.zeros(6), 0.01, u)
    c = tracking_cost(sys64, W, r64, np.zeros(6), 0.01, np.asarray(sol.u[0, :-1], float))
    assert abs(c - c_qp) <= 3e-3 * c_qp
