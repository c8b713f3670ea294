"""Constrained LQT (lqtjax.constrained) against a dense QP solved by a primal-dual interior
point method in numpy (tests/dense_qp.py), exact ZOH matrices from scipy, and finite
differences."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dense_qp import dense_qp as _dense_qp
from exact import zoh_np

import lqtjax as lqt
from lqtjax import constrained as C
from lqtjax.core.system import LinearSystem

TIGHT = C.Settings(rho=1.0, eps_abs=1e-10, eps_rel=1e-10, max_iter=20000)
# the longer cases (each compiles its own shapes, ~10-30 s on 2 busy cores): opt in with
# LQTJAX_CONSTRAINED=full (make test-limits)
full = pytest.mark.skipif(os.environ.get("LQTJAX_CONSTRAINED") != "full",
                          reason="long; set LQTJAX_CONSTRAINED=full (make test-limits)")


def _triple_integrator(dof, dtype=None):
    """Test-only plant: position, velocity, acceleration per axis; u = jerk."""
    I = jnp.eye(dof, dtype=dtype)
    Z = jnp.zeros_like(I)
    return LinearSystem(jnp.block([[Z, I, Z], [Z, Z, I], [Z, Z, Z]]),
                        jnp.concatenate([Z, Z, I]), jnp.concatenate([I, Z, Z], axis=1))


def _sine_case(dtype=jnp.float64):
    system = lqt.systems.double_integrator(1, dtype=dtype)
    dt, N = 0.1, 14
    t = np.arange(N + 1) * dt
    ref = jnp.asarray(np.sin(3 * t)[:, None] * np.array([1.0]), dtype)
    limits = C.derivative_limits(system, vmax=0.5, amax=3.0)
    return system, lqt.Weights(Q=100.0, P=1.0, S=10.0), ref, dt, limits


def test_equals_dense_qp_double_integrator():
    system, W, ref, dt, limits = _sine_case()
    x0 = jnp.zeros(2)
    sol = C.solve_constrained(system, W, ref, dt, limits, x0, settings=TIGHT)
    x, u = _dense_qp(system, W, np.asarray(ref), np.zeros(2), dt, limits)
    assert int(sol.status) == C.SOLVED and bool(sol.feasible)
    assert np.abs(x[:, 1]).max() == pytest.approx(0.5, rel=1e-6)  # the limits are active
    assert np.abs(u).max() == pytest.approx(3.0, rel=1e-6)
    np.testing.assert_allclose(sol.u[:-1], u, atol=1e-6 * np.abs(u).max())
    np.testing.assert_allclose(sol.x, x, atol=1e-6 * np.abs(x).max())


@full
def test_equals_dense_qp_triple_integrator_with_arrival():
    system = _triple_integrator(2)
    dt, N = 0.1, 16
    wp = jnp.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    ref = lqt.references.waypoint_path(wp, 1.0, dt, N)
    W = lqt.Weights(Q=1e3, P=1e-2)
    limits = C.derivative_limits(system, vmax=1.2, amax=3.0, jmax=20.0)
    term = C.arrival(system, ref, tol=(1e-2, 1e-2, 1e-1))
    x0 = lqt.rest_state(system, ref[0])
    sol = C.solve_constrained(system, W, ref, dt, limits, x0, terminal=term, settings=TIGHT)
    x, u = _dense_qp(system, W, np.asarray(ref), np.asarray(x0), dt, limits, term)
    assert int(sol.status) == C.SOLVED
    assert np.abs(u).max() == pytest.approx(20.0, rel=1e-6)  # jerk limit active
    np.testing.assert_allclose(sol.u[:-1], u, atol=1e-6 * np.abs(u).max())
    np.testing.assert_allclose(sol.x, x, atol=1e-6 * np.abs(x).max())


def test_inactive_limits_equal_unconstrained_discrete_solve():
    system, W, ref, dt, _ = _sine_case()
    loose = C.derivative_limits(system, vmax=1e3, amax=1e4)
    sol = C.solve_constrained(system, W, ref, dt, loose, settings=TIGHT)
    ref_sol = lqt.solve(system, W, ref, dt, method="discrete")
    np.testing.assert_allclose(sol.u, ref_sol.u, atol=1e-8 * np.abs(ref_sol.u).max())


@full
def test_bounds_hold_on_random_paths_batched_and_warm_start():
    system = _triple_integrator(2)
    dt, N, B = 0.02, 60, 4
    refs = lqt.references.random_waypoint_paths(jax.random.key(3), B, 4, 2, dt, N, speed=1.5)
    vmax, amax, jmax = np.array([0.8, 1.0]), 3.0, 30.0
    limits = C.derivative_limits(system, vmax=vmax, amax=amax, jmax=jmax)
    W = lqt.Weights(Q=1e3, P=1e-2)
    x0 = lqt.rest_state(system, refs[:, 0])
    sol = C.solve_constrained(system, W, refs, dt, limits, x0)
    assert sol.x.shape == (B, N + 1, 6) and sol.status.shape == (B,)
    assert np.all(sol.status == C.SOLVED) and np.all(sol.feasible)
    x, u = np.asarray(sol.x), np.asarray(sol.u)
    assert np.all(np.abs(x[..., 2:4]) <= vmax * (1 + 1e-3))
    assert np.all(np.abs(x[..., 4:6]) <= amax * (1 + 1e-3))
    assert np.all(np.abs(u) <= jmax * (1 + 1e-3))
    assert np.abs(x[..., 2:4]).max() > 0.99 * vmax.min()  # the limits bind somewhere
    Ad, Bd = zoh_np(*(np.asarray(a) for a in system[:2]), dt)  # dynamics hold exactly
    np.testing.assert_allclose(x[:, 1:], x[:, :-1] @ Ad.T + u[:, :-1] @ Bd.T, atol=1e-10)
    rev = C.solve_constrained(system, W, refs[::-1], dt, limits, x0[::-1])  # paths independent
    np.testing.assert_allclose(rev.u[::-1], sol.u, atol=1e-12)
    again = C.solve_constrained(system, W, refs, dt, limits, x0, warm_start=sol.warm)
    assert np.all(again.iterations <= 20) and np.all(again.iterations < sol.iterations)
    # both converged to the stopping tolerances (dual 1e-3 relative): equal to about that
    np.testing.assert_allclose(again.x, sol.x, atol=2e-3 * np.abs(x).max())


@full
def test_time_scale_returns_feasible_factor():
    system = _triple_integrator(2)
    dt, N = 0.04, 60
    wp = jnp.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    refs = jnp.stack([lqt.references.waypoint_path(wp, 1.0, dt, N),
                      lqt.references.waypoint_path(3 * wp, 3.0, dt, N)])
    limits = C.derivative_limits(system, vmax=1.0, amax=3.0, jmax=30.0)
    W = lqt.Weights(Q=1e3, P=1e-3)
    x0 = lqt.rest_state(system, refs[:, 0])
    at_one = C.solve_constrained(system, W, refs, dt, limits, x0,
                                 terminal=C.arrival(system, refs))
    assert bool(at_one.feasible[0]) and not bool(at_one.feasible[1])
    assert int(at_one.status[1]) == C.PRIMAL_INFEASIBLE  # 3 m in 2.4 s at 1 m/s: impossible
    ts = C.time_scale(system, W, refs, dt, limits, x0, steps=8)
    s = np.asarray(ts.scale)
    assert s[0] == 1.0 and 1.25 < s[1] < 8.0 and np.all(ts.feasible)
    two = jnp.stack([refs[1], refs[1]])  # independent re-solves, at the shapes compiled above
    for factor, want in ((s[1], True), (s[1] / 1.05, False)):
        check = C.solve_constrained(system, W, two, dt * float(factor), limits, x0[::-1],
                                    terminal=C.arrival(system, two))
        assert bool(check.feasible[0]) == want
    assert np.abs(ts.y[1, -1] - refs[1, -1]).max() <= 1e-3 * (1 + 1e-3)


@full  # ~33 s of compilation (the unrolled scan): in make test-limits, out of the 15-minute default
def test_gradients_of_unrolled_solve_match_finite_differences():
    system, _, ref, dt, limits = _sine_case()

    def loss(theta, settings):
        Wt = lqt.Weights(Q=jnp.exp(theta[0]), P=1.0, S=10.0)
        sol = C.solve_constrained(system, Wt, ref * theta[1], dt, limits, settings=settings)
        return jnp.sum(sol.u**2) + jnp.sum(sol.x[:, 0] * ref[:, 0])

    theta = jnp.array([np.log(100.0), 1.0])
    unrolled = TIGHT._replace(unrolled=True, max_iter=150)  # converges in ~50
    g = jax.grad(loss)(theta, unrolled)
    h = 1e-5
    fd = [(loss(theta.at[i].add(h), TIGHT) - loss(theta.at[i].add(-h), TIGHT)) / (2 * h)
          for i in range(2)]
    np.testing.assert_allclose(g, fd, rtol=1e-5)
    assert np.all(np.abs(np.asarray(fd)) > 1e-2)


@full
def test_float32():
    system, W, ref, dt, limits = _sine_case(jnp.float32)
    sol = C.solve_constrained(system, W, ref, dt, limits)
    assert sol.u.dtype == jnp.float32 and sol.x.dtype == jnp.float32
    assert int(sol.status) == C.SOLVED and bool(sol.feasible)
    _, u = _dense_qp(system, W, np.asarray(ref, float), np.zeros(2), dt, limits)
    np.testing.assert_allclose(sol.u[:-1], u, atol=3e-3 * np.abs(u).max())


def test_bad_input():
    system, W, ref, dt, limits = _sine_case()
    with pytest.raises(ValueError, match="jmax"):
        C.derivative_limits(system, jmax=1.0)  # jerk of a double integrator needs u'
    with pytest.raises(ValueError, match="vmax must be positive"):
        C.derivative_limits(system, vmax=-1.0)
    with pytest.raises(ValueError, match=r"lower <= upper"):
        C.solve_constrained(system, W, ref, dt, limits._replace(lower=limits.upper + 1))
    with pytest.raises(ValueError, match=r"reference must have shape \(\.\.\., N\+1, 1\)"):
        C.solve_constrained(system, W, jnp.zeros((5, 2)), dt, limits)
    with pytest.raises(ValueError, match=r"limits must have Cx \(c, 2\)"):
        C.solve_constrained(system, W, ref, dt, limits._replace(Cx=jnp.zeros((2, 3))))
    with pytest.raises(TypeError, match="limits must be"):
        C.solve_constrained(system, W, ref, dt, (1, 2))
    with pytest.raises(ValueError, match="dt must be"):
        C.solve_constrained(system, W, ref, -0.1, limits)


def test_path_deviation_equals_dense_sampling_of_the_polyline():
    """C.path_deviation against the distance to 20,000 points per segment (numpy)."""
    rng = np.random.default_rng(3)
    r = np.cumsum(rng.standard_normal((2, 6, 3)), axis=1)
    r[0, 3] = r[0, 2]  # a zero-length segment
    y = r[:, rng.integers(0, 6, 9)] + 0.3 * rng.standard_normal((2, 9, 3))
    s = np.linspace(0.0, 1.0, 20_001)[:, None]
    want = []
    for b in range(2):
        pts = np.concatenate([r[b, j] + s * (r[b, j + 1] - r[b, j]) for j in range(5)])
        want.append(max(np.linalg.norm(pts - yk, axis=1).min() for yk in y[b]))
    got = np.asarray(C.path_deviation(y, r))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 + 1e-4 * np.max(want))
    with pytest.raises(ValueError, match="deviation"):
        C.time_scale(_triple_integrator(1), lqt.Weights(Q=1.0, P=1.0), r[:1, :, :1], 0.1,
                     C.derivative_limits(_triple_integrator(1), vmax=1.0), deviation="space")


@full
def test_time_scale_geometric_deviation_is_never_slower():
    """The path deviation is at most the time-aligned one (r_k lies on the polyline), so the
    smallest feasible factor under it is no larger, and the result keeps to the path."""
    system = _triple_integrator(2)
    dt, N = 0.04, 80
    wp = jnp.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    refs = lqt.references.waypoint_path(wp, 1.0, dt, N)[None]
    limits = C.derivative_limits(system, vmax=1.0, amax=3.0, jmax=30.0)
    W, x0 = lqt.Weights(Q=1e3, P=1e-3), lqt.rest_state(system, refs[:, 0])
    by_time = C.time_scale(system, W, refs, dt, limits, x0, max_deviation=0.05, steps=6)
    by_path = C.time_scale(system, W, refs, dt, limits, x0, max_deviation=0.05, steps=6,
                           deviation="path")
    assert bool(by_path.feasible[0]) and float(by_path.scale[0]) <= float(by_time.scale[0])
    assert float(C.path_deviation(by_path.y, refs)[0]) <= 0.05
