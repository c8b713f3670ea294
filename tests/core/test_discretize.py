"""lqt.zoh against SciPy's zero-order hold and the double integrator's closed form."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

import lqtjax as lqt

# one compilation per shape instead of op-by-op dispatch (which compiles every primitive)
zoh = jax.jit(lqt.zoh, static_argnums=2)


def test_double_integrator_closed_form():
    dt = 0.01
    A, B, _ = lqt.systems.double_integrator(1)
    Ad, Bd = zoh(A, B, dt)
    np.testing.assert_allclose(Ad, [[1.0, dt], [0.0, 1.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Bd, [[dt**2 / 2], [dt]], rtol=1e-13, atol=1e-18)


@pytest.mark.parametrize(("n", "m", "seed"), [(1, 1, 0), (3, 2, 1), (6, 3, 2)])
def test_matches_scipy_cont2discrete(n, m, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    dt = 0.05
    Ad, Bd = zoh(jnp.asarray(A), jnp.asarray(B), dt)
    Ad_ref, Bd_ref, *_ = scipy.signal.cont2discrete((A, B, np.eye(n), np.zeros((n, m))), dt,
                                                    method="zoh")
    np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Bd, Bd_ref, rtol=1e-12, atol=1e-13)
    # Bd = int_0^dt expm(A s) ds B by quadrature (a third, unrelated route)
    Bd_quad, _ = scipy.integrate.quad_vec(lambda s: scipy.linalg.expm(A * s) @ B, 0.0, dt,
                                          epsabs=1e-15, epsrel=1e-13)
    np.testing.assert_allclose(Bd, Bd_quad, rtol=1e-11, atol=1e-14)


def test_hydraulic_servo_zoh_simulates_held_input():
    """x_{k+1} = Ad x_k + Bd u_k equals an accurate ODE solve with u held over the step."""
    A, B, _ = (np.asarray(a) for a in lqt.systems.hydraulic_servo(30.0, 0.4, 1.0))
    dt = 0.02
    Ad, Bd = (np.asarray(a) for a in zoh(jnp.asarray(A), jnp.asarray(B), dt))
    x0, u = np.array([0.3, -1.0, 2.0]), np.array([0.7])
    ivp = scipy.integrate.solve_ivp(lambda t, x: A @ x + B @ u, (0.0, dt), x0, method="DOP853",
                                    rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(Ad @ x0 + Bd @ u, ivp.y[:, -1], rtol=1e-10, atol=1e-12)


def test_float32_stays_float32():
    A, B, _ = lqt.systems.double_integrator(2, dtype=jnp.float32)
    Ad, Bd = zoh(A, B, 1e-3)
    assert Ad.dtype == jnp.float32 and Bd.dtype == jnp.float32
