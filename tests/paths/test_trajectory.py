"""The continuous-time trajectory (lqtjax.paths.trajectory): exact at the samples, against a finer
solve between them, exact for the zero-order hold, and the triple integrator's smooth start."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core import numerics
from lqtjax.paths import trajectory as interpolate

DT, N, FINE = 0.05, 40, 4  # the coarse grid; the solve runs on a grid FINE times finer
W = lqt.Weights(Q=100.0, P=1.0)


def _reference(dt, n):
    """A ramp from rest that turns back at t = 1 s (a sample of every grid used here) and
    stops at t = 1.5 s: straight lines between the samples, so refining the grid keeps the
    same continuous-time reference."""
    t = dt * np.arange(n + 1)
    return np.interp(t, [0.0, 1.0, 1.5, 2.0], [0.0, 1.0, 0.5, 0.5])[:, None]


# The double integrator with a third, decoupled stable state: the shapes of the triple
# integrator's (n = 3, m = p = 1), so that one compiled solve serves both plants.
DOUBLE3 = lqt.LinearSystem(jnp.array([[0.0, 1, 0], [0, 0, 0], [0, 0, -1]]),
                           jnp.array([[0.0], [1], [0]]), jnp.array([[1.0, 0, 0]]))


def _fine(system):
    """The continuous solution on the fine grid (exact at any grid) and its trajectory."""
    ref = _reference(DT / FINE, N * FINE)
    sol = lqt.solve(system, W, ref, DT / FINE, lqt.rest_state(system, ref[0]))
    return sol, interpolate.from_solution(sol, system, W, ref)


def _coarse(traj):
    """The same solution seen only at the coarse samples (every FINE-th)."""
    return traj._replace(t=traj.t[::FINE], x=traj.x[::FINE], u=traj.u[::FINE],
                         du=traj.du[::FINE])


@pytest.fixture(scope="module")
def double():
    return _fine(DOUBLE3)


@pytest.fixture(scope="module")
def triple():
    return _fine(lqt.systems.triple_integrator(1))


def test_hermite_is_the_rk4_midpoint_and_exact_for_cubics():
    h, t0 = 0.3, 0.7
    c = np.array([1.0, 2.0, -1.0, 0.5])  # y = 1 + 2t - t^2 + t^3 / 2

    def y(t):
        return c[0] + c[1] * t + c[2] * t**2 + c[3] * t**3

    def dy(t):
        return c[1] + 2 * c[2] * t + 3 * c[3] * t**2

    y0, y1, d0, d1 = y(t0), y(t0 + h), dy(t0), dy(t0 + h)
    mid, _ = interpolate.hermite(y0, y1, d0, d1, h, 0.5)
    np.testing.assert_allclose(mid, numerics.hermite_mid(y0, y1, d0, d1, h), rtol=1e-15)
    s = np.linspace(0.0, 1.0, 9)
    got, dgot = interpolate.hermite(y0, y1, d0, d1, h, s)
    np.testing.assert_allclose(got, y(t0 + s * h), rtol=1e-14)
    np.testing.assert_allclose(dgot, dy(t0 + s * h), rtol=1e-13)


def test_at_the_samples_it_is_the_solution(double, triple):
    sol, traj = double
    pt = interpolate.evaluate(traj, sol.t)
    np.testing.assert_allclose(pt.position, sol.y, atol=1e-13)
    np.testing.assert_allclose(pt.velocity, sol.x[:, 1:2], atol=1e-12)  # x = (q, q', .)
    np.testing.assert_allclose(pt.acceleration, sol.u, atol=1e-11)  # q'' = u
    np.testing.assert_allclose(pt.x, sol.x, atol=1e-13)
    np.testing.assert_allclose(pt.u, sol.u, atol=1e-13)
    for a, b in zip(interpolate.at_samples(traj), pt, strict=True):  # the NumPy twin
        np.testing.assert_allclose(a, b, atol=1e-12)
    sol, traj = triple
    pt = interpolate.evaluate(traj, sol.t)
    np.testing.assert_allclose(pt.velocity, sol.x[:, 1:2], atol=1e-12)  # x = (q, q', q'')
    np.testing.assert_allclose(pt.acceleration, sol.x[:, 2:], atol=1e-11)


@pytest.mark.parametrize("plant", ["double", "triple"])
def test_between_samples_against_a_finer_solve(request, plant):
    """The continuous method is exact at any grid, so the solution FINE times finer is the
    solution between the coarse samples. The cubic Hermite pieces through the coarse samples
    must be far closer to it than straight lines between the samples: error h^4/384 |y''''|
    against h^2/8 |y''|, about (h omega)^2 / 48 = 5e-4 times for the closed-loop bandwidth
    omega = (q/p)^(1/4) of the double integrator (the triple's (q/p)^(1/6) is slower)."""
    fine, traj = request.getfixturevalue(plant)
    pt = interpolate.evaluate(_coarse(traj), fine.t)
    exact = interpolate.evaluate(traj, fine.t)  # at its own samples: the solution (tested above)

    def lerp(a):  # straight lines between the coarse samples
        a = np.asarray(a)[::FINE]
        return np.stack([np.interp(fine.t, fine.t[::FINE], a[:, j])
                         for j in range(a.shape[1])], -1)

    for name in ("position", "velocity", "acceleration"):
        got, want = np.asarray(getattr(pt, name)), np.asarray(getattr(exact, name))
        err = np.abs(got - want).max()
        err_linear = np.abs(lerp(want) - want).max()
        assert 0 < err < 1e-2 * err_linear, (name, err, err_linear)


def test_zero_order_hold_is_exact_between_samples():
    """method="discrete" holds u over each step, so for the double integrator q is a quadratic
    on each step: q(t_k + s) = q_k + v_k s + u_k s^2 / 2, v = v_k + u_k s, q'' = u_k. Samples of
    such a motion (any held u) are interpolated exactly."""
    rng = np.random.default_rng(0)
    u = rng.normal(size=(N + 1, 1))
    q, v = np.zeros(N + 1), np.zeros(N + 1)
    for k in range(N):  # the exact ZOH step
        q[k + 1] = q[k] + v[k] * DT + 0.5 * u[k, 0] * DT**2
        v[k + 1] = v[k] + u[k, 0] * DT
    system = lqt.systems.double_integrator(1)
    sol = lqt.Solution(t=jnp.asarray(DT * np.arange(N + 1)), x=jnp.stack([q, v], -1),
                       u=jnp.asarray(u), y=None, h=None, G=None, R=None, cost=None)
    traj = interpolate.from_solution(sol, system, method="discrete")
    np.testing.assert_allclose(interpolate.at_samples(traj).acceleration, u, atol=1e-14)
    k = np.arange(N)
    for s in (0.1, 0.5, 0.9):
        pt = interpolate.evaluate(traj, DT * (k + s))
        np.testing.assert_allclose(pt.position[:, 0], q[k] + v[k] * s * DT
                                   + 0.5 * u[k, 0] * (s * DT) ** 2, atol=1e-14)
        np.testing.assert_allclose(pt.velocity[:, 0], v[k] + u[k, 0] * s * DT, atol=1e-14)
        np.testing.assert_allclose(pt.acceleration[:, 0], u[k, 0], atol=1e-14)


def test_triple_integrator_starts_smoothly_from_rest(double, triple):
    """From rest the double integrator's acceleration (its control) jumps at t = 0; the triple
    integrator's is a state: it starts at 0 and leaves it at a finite jerk u(0)."""
    sol_d, traj_d = double
    sol, traj = triple
    eps = DT * np.array([0.0, 1 / 8, 1 / 4, 1 / 2, 1.0])
    acc = np.asarray(interpolate.evaluate(traj, eps).acceleration[:, 0])
    assert acc[0] == 0.0 and float(sol.x[0, 2]) == 0.0
    jerk = np.abs(np.asarray(sol.u)).max()
    assert np.all(np.abs(acc[1:]) <= 1.01 * jerk * eps[1:])  # continuous: no jump at t = 0
    assert np.isfinite(float(sol.u[0, 0]))
    acc_double = np.asarray(interpolate.evaluate(traj_d, eps).acceleration[:, 0])
    assert acc_double[0] == pytest.approx(float(sol_d.u[0, 0]))
    assert abs(acc_double[0]) > 10 * abs(acc[2])  # the jump the triple integrator avoids


def test_float32_keeps_dtype_and_agrees_with_float64(double):
    _, traj64 = double
    traj32 = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a,
        traj64)
    t = np.linspace(0.0, DT * N, 97)
    pt32, pt64 = interpolate.evaluate(traj32, t), interpolate.evaluate(traj64, t)
    for a, b in zip(pt32, pt64, strict=True):
        assert a.dtype == jnp.float32
        np.testing.assert_allclose(a, b, atol=3e-6 * np.abs(np.asarray(b)).max())


def test_trajectory_is_a_pytree(double):
    sol, traj = double
    leaves, tree = jax.tree_util.tree_flatten(traj)
    assert len(leaves) == 8  # t, x, u, du, hold and the plant's A, B, D
    again = jax.tree_util.tree_unflatten(tree, leaves)
    t = sol.t[::-1] * 0.999  # the query shape of the other tests: no new compile
    for a, b in zip(interpolate.evaluate(again, t), interpolate.evaluate(traj, t), strict=True):
        np.testing.assert_array_equal(a, b)
