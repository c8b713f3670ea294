"""ADMM convergence at default settings (adaptive ρ ladder, Anderson acceleration) on the paths
of issue 19, against the dense QP; the one definition of feasible (constrained.verdict)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dense_qp import tracking_cost
from test_constrained import _dense_qp

import lqtjax as lqt
from lqtjax import constrained as C
from lqtjax.paths.references import random_waypoint_paths


def _issue_family(dtype, B=3, N=100):
    """The report of issue 19: 3 axes, triple integrator, 5 waypoints, speed 1, extent 1,
    vmax 0.8, amax 3, jmax 20, Q = 1e4, P = 1 (the old fixed ρ stopped at max_iter on all)."""
    system = lqt.systems.triple_integrator(3, dtype=dtype)
    r = random_waypoint_paths(jax.random.PRNGKey(0), B, 5, 3, 0.01, N, speed=1.0, extent=1.0,
                              dtype=dtype)
    return system, lqt.Weights(Q=1e4, P=1.0), r, C.derivative_limits(system, vmax=0.8,
                                                                       amax=3.0, jmax=20.0)


@pytest.fixture(scope="module")
def issue_solutions():
    out = {}
    for dtype in (jnp.float64, jnp.float32):
        system, W, r, limits = _issue_family(dtype)
        out[dtype] = (system, W, r, limits, C.solve_constrained(system, W, r, 0.01, limits))
    return out


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32], ids=["float64", "float32"])
def test_issue_paths_converge_at_default_settings(issue_solutions, dtype):
    sol = issue_solutions[dtype][-1]
    assert np.all(np.asarray(sol.status) == C.SOLVED), sol.status
    assert np.all(np.asarray(sol.feasible)) and np.all(np.asarray(sol.reason) == C.FEASIBLE)
    assert np.asarray(sol.iterations).max() <= 1000, sol.iterations
    assert float(np.max(sol.violation)) <= C.FEASIBLE_VIOLATION


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32], ids=["float64", "float32"])
def test_issue_paths_median_iterations_with_polishing(issue_solutions, dtype):
    """Iteration-count regression (issue 19's goal: median <= 100 at default settings): the
    seeded issue family stops by the first or second polishing attempt."""
    sol = issue_solutions[dtype][-1]
    assert np.median(np.asarray(sol.iterations)) <= 100, sol.iterations
    assert np.any(np.asarray(sol.polished)), sol.polished


def test_issue_path_equals_the_dense_qp(issue_solutions):
    system, W, r, limits, sol = issue_solutions[jnp.float64]
    r0 = np.asarray(r[0])
    _, u = _dense_qp(system, W, r0, np.zeros(9), 0.01, limits)
    # converged to the stopping tolerances (1e-4 primal, 1e-3 dual): u within 2 % of the
    # optimum's peak, the cost within 1e-3 relative
    np.testing.assert_allclose(sol.u[0, :-1], u, atol=2e-2 * np.abs(u).max())

    def cost(u):
        return tracking_cost(system, W, r0, np.zeros(9), 0.01, u)

    assert abs(cost(np.asarray(sol.u[0, :-1])) - cost(u)) <= 1e-3 * cost(u)


def test_a_max_iter_stop_is_never_feasible():
    system, W, r, limits = _issue_family(jnp.float64, B=2)
    sol = C.solve_constrained(system, W, r, 0.01, limits, settings=C.Settings(max_iter=20))
    assert np.all(np.asarray(sol.status) == C.MAX_ITER)
    assert not np.any(np.asarray(sol.feasible))
    assert np.all(np.asarray(sol.reason) == C.NOT_CONVERGED)


def test_verdict_names_the_first_failed_part():
    status = np.array([C.SOLVED, C.MAX_ITER, C.PRIMAL_INFEASIBLE, C.NON_FINITE, C.SOLVED,
                       C.SOLVED, C.MAX_ITER])
    viol = np.array([1e-4, 1e-4, 1e-4, np.nan, 2e-3, 1e-4, 2e-3])
    dev = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.3, 0.3])
    ok, reason = C.verdict(status, viol, dev, 0.2)
    assert np.asarray(ok).tolist() == [True] + [False] * 6
    assert np.asarray(reason).tolist() == [C.FEASIBLE, C.NOT_CONVERGED, C.INFEASIBLE,
                                           C.NOT_FINITE, C.OUT_OF_BOUNDS, C.DEVIATES,
                                           C.NOT_CONVERGED]
    ok, reason = C.verdict(status[:1], np.array([np.nan]))  # NaN violation is never feasible
    assert not bool(ok[0]) and int(reason[0]) == C.OUT_OF_BOUNDS
    assert set(C.VERDICT_NAMES) == {C.FEASIBLE, C.NOT_CONVERGED, C.INFEASIBLE, C.NOT_FINITE,
                                    C.OUT_OF_BOUNDS, C.DEVIATES}


def test_bad_settings():
    system, W, r, limits = _issue_family(jnp.float64, B=1, N=10)
    for bad, match in ((dict(rho_ladder=4), "rho_ladder"), (dict(rho_step=1.0), "rho_step"),
                       (dict(rho=0.0), "rho must")):
        with pytest.raises(ValueError, match=match):
            C.solve_constrained(system, W, r, 0.01, limits, settings=C.Settings(**bad))


def _zoh_velocity_peak(x, u, dt, axes, fine=64):
    """max |v| of the triple integrator's exact ZOH trajectory: on each interval
    v(τ) = v_k + a_k τ + j_k τ²/2 (states (q, v, a) per axis, u = jerk), sampled finely."""
    tau = np.linspace(0.0, dt, fine)[:, None, None]
    v, a, j = x[:-1, axes:2 * axes], x[:-1, 2 * axes:], u[:-1]
    return np.abs(v[None] + a[None] * tau + j[None] * tau**2 / 2).max()


def test_limits_hold_between_the_samples_with_dt():
    """derivative_limits(dt=...) tightens vmax by jmax dt²/8: the continuous-time ZOH velocity
    then keeps vmax; without it the velocity between the samples goes over (coarse dt)."""
    system = lqt.systems.triple_integrator(1)
    dt, N, vmax, amax, jmax = 0.1, 40, 0.5, 4.0, 8.0
    wp = jnp.array([[0.0], [1.5], [0.2]])
    ref = lqt.references.waypoint_path(wp, 1.0, dt, N)
    W = lqt.Weights(Q=1e4, P=1.0)
    peaks = {}
    for name, kw in (("samples", {}), ("between", {"dt": dt})):
        limits = C.derivative_limits(system, vmax=vmax, amax=amax, jmax=jmax, **kw)
        sol = C.solve_constrained(system, W, ref, dt, limits)
        assert bool(sol.feasible)
        peaks[name] = _zoh_velocity_peak(np.asarray(sol.x), np.asarray(sol.u), dt, 1)
        if name == "between":  # the continuous-time evaluator, 64 points a step
            traj = lqt.interpolate.from_solution(sol, system, method="discrete", dt=dt)
            t = (dt * np.arange(N)[:, None] + np.linspace(0.0, dt, 64)[None]).ravel()
            pt = traj(jnp.asarray(t))
            v, a = np.abs(np.asarray(pt.velocity)), np.abs(np.asarray(pt.acceleration))
            assert v.max() <= vmax * (1 + 1e-3) and a.max() <= amax * (1 + 1e-3)
            np.testing.assert_allclose(v.max(), peaks[name], rtol=1e-9)  # the ZOH polynomial's
    assert peaks["between"] <= vmax * (1 + 1e-3)
    assert peaks["samples"] > vmax * (1 + 1e-3)  # the excursion the tightening removes
    np.testing.assert_allclose(
        C.derivative_limits(system, vmax=vmax, jmax=jmax, dt=dt).upper[0], vmax - jmax * dt**2 / 8)
    with pytest.raises(ValueError, match="needs the bound of derivative 3"):
        C.derivative_limits(system, vmax=vmax, dt=dt)
    with pytest.raises(ValueError, match="no room"):
        C.derivative_limits(system, vmax=0.01, jmax=jmax, dt=dt)


FAMILIES = [(plant, axes, speed) for plant in ("double", "triple") for axes in (2, 3)
            for speed in (0.5, 1.0, 2.0, 4.0)]


@pytest.mark.long
@pytest.mark.parametrize("plant,axes,speed", FAMILIES)
def test_random_families_against_the_dense_qp(plant, axes, speed):
    """Issue 19's families (double/triple integrator, 2-3 axes, path speed 0.5-4x vmax), float64
    and float32, default settings: no max_iter stop; a path reported feasible holds its bounds
    to FEASIBLE_VIOLATION (checked on x, u) and its cost is within 1e-3 of the dense QP's."""
    vmax, amax, jmax, dt, N, B = 0.8, 3.0, 20.0, 0.02, 40, 4
    for dtype in (jnp.float64, jnp.float32):
        system = (lqt.systems.triple_integrator(axes, dtype=dtype) if plant == "triple"
                  else lqt.systems.double_integrator(axes, dtype=dtype))
        kw = dict(vmax=vmax, amax=amax, **({"jmax": jmax} if plant == "triple" else {}))
        limits = C.derivative_limits(system, **kw)
        r = random_waypoint_paths(jax.random.PRNGKey(axes * 10 + int(4 * speed)), B, 4, axes,
                                  dt, N, speed=speed * vmax, dtype=dtype)
        W = lqt.Weights(Q=1e4, P=1.0)
        sol = C.solve_constrained(system, W, r, dt, limits)
        assert not np.any(np.asarray(sol.status) == C.MAX_ITER), sol.iterations
        n = system.n_states
        for b in range(B):
            if not bool(sol.feasible[b]):
                continue
            x, u = np.asarray(sol.x[b], float), np.asarray(sol.u[b], float)
            v = x[:, axes:2 * axes]
            acc = x[:, 2 * axes:] if plant == "triple" else u
            assert np.abs(v).max() <= vmax * (1 + C.FEASIBLE_VIOLATION)
            assert np.abs(acc).max() <= amax * (1 + C.FEASIBLE_VIOLATION)
            if plant == "triple":
                assert np.abs(u).max() <= jmax * (1 + C.FEASIBLE_VIOLATION)
            rb = np.asarray(r[b], float)
            sys64 = lqt.LinearSystem(*(jnp.asarray(a, jnp.float64) for a in system))
            lim64 = C.Limits(*(jnp.asarray(a, jnp.float64) for a in limits))
            _, u_qp = _dense_qp(sys64, W, rb, np.zeros(n), dt, lim64)

            tol = 1e-3 if dtype == jnp.float64 else 3e-3
            if bool(sol.polished[b]) and dtype == jnp.float64:  # the optimum, to rounding
                np.testing.assert_allclose(u[:-1], u_qp, atol=1e-6 * np.abs(u_qp).max())
            c_qp = tracking_cost(sys64, W, rb, np.zeros(n), dt, u_qp)
            assert tracking_cost(sys64, W, rb, np.zeros(n), dt, u[:-1]) <= c_qp * (1 + tol) + 1e-9


@pytest.mark.long
@pytest.mark.parametrize("plant,axes,speed", FAMILIES)
def test_random_families_iteration_goals(plant, axes, speed):
    """Issue 19's convergence goal at default settings on 16 seeded paths per family (N = 100,
    the families of experiments/limits_convergence.py): median <= 100, 99th percentile <= 500,
    no max_iter stop, in float64 and float32."""
    for dtype in (jnp.float64, jnp.float32):
        system = (lqt.systems.triple_integrator(axes, dtype=dtype) if plant == "triple"
                  else lqt.systems.double_integrator(axes, dtype=dtype))
        kw = dict(vmax=0.8, amax=3.0, **({"jmax": 20.0} if plant == "triple" else {}))
        r = random_waypoint_paths(jax.random.PRNGKey(7 * axes + int(4 * speed)), 16, 5, axes,
                                  0.01, 100, speed=speed * 0.8, extent=1.0, dtype=dtype)
        sol = C.solve_constrained(system, lqt.Weights(Q=1e4, P=1.0), r, 0.01,
                                  C.derivative_limits(system, **kw))
        it = np.asarray(sol.iterations)
        assert np.median(it) <= 100 and np.percentile(it, 99) <= 500, it
        assert not np.any(np.asarray(sol.status) == C.MAX_ITER)
        assert np.all(np.asarray(sol.feasible) == (np.asarray(sol.status) == C.SOLVED))
