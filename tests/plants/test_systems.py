"""Plants: the hydraulic servo (7)-(9), its load-pressure origin (5)-(6), (39) and (21)-(22)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from lqtjax.plants import systems as S

# a plausible joint: J = 2 kg m^2, Dm = 1e-4 m^3/rad, beta = 1.4e9 Pa, V = 1e-3 m^3,
# C_tp = 2e-12 m^3/(s Pa), K_q = 1e-4 m^3/(s per valve unit)
BETA, V, CTP, KQ, J, DM = 1.4e9, 1e-3, 2e-12, 1e-4, 2.0, 1e-4
C, DQ, KV = -4 * BETA * CTP / V, -4 * BETA * DM / V, 4 * BETA * KQ / V


def _step_output(system, t):
    """y(t) for a unit step from rest, by the matrix exponential of the augmented system."""
    A, B, D = (np.asarray(x) for x in system)
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = A, B
    return np.array([(D @ scipy.linalg.expm(M * ti)[:n, n:])[0, 0] for ti in t])


def test_hydraulic_servo_matrices():
    w, z, k = 18.5, 0.3, 1.7
    sys = S.hydraulic_servo(w, z, k)
    np.testing.assert_array_equal(
        sys.A, [[0, 1, 0], [0, 0, 1], [0, -(w**2), -2 * z * w]]
    )  # (7)-(9)
    np.testing.assert_array_equal(sys.B, [[0], [0], [k * w**2]])
    np.testing.assert_array_equal(sys.D, [[1, 0, 0]])
    assert (sys.n_states, sys.n_inputs, sys.n_outputs) == (3, 1, 1)
    assert sys.A.dtype == jnp.float64
    # q / v = K w^2 / (s (s^2 + 2 z w s + w^2)): an integrator with velocity gain K
    num, den = scipy.signal.ss2tf(*(np.asarray(x) for x in sys), np.zeros((1, 1)))
    np.testing.assert_allclose(den, [1, 2 * z * w, w**2, 0], rtol=1e-12)
    np.testing.assert_allclose(np.trim_zeros(num[0].round(9), "f"), [k * w**2], rtol=1e-9)


def test_single_integrator_and_ramp_gain():
    sys = S.single_integrator(2.5)
    np.testing.assert_array_equal(sys.A, [[0.0]])
    np.testing.assert_array_equal(sys.B, [[2.5]])
    np.testing.assert_array_equal(sys.D, [[1.0]])
    # the servo's step response approaches K (t - 2 zeta / omega_h): (39) plus a lag
    w, z, k = 40.0, 0.5, 2.5
    t = np.array([2.0, 3.0])
    np.testing.assert_allclose(
        _step_output(S.hydraulic_servo(w, z, k), t), k * (t - 2 * z / w), rtol=1e-9
    )
    np.testing.assert_allclose(_step_output(sys, t), k * t, rtol=1e-12)


def test_load_pressure_joint_matrices():
    sys = S.load_pressure_joint(J, C, DQ, KV, DM)
    np.testing.assert_allclose(sys.A, [[0, 1, 0], [0, 0, DM / J], [0, DQ, C]], rtol=1e-15)
    np.testing.assert_allclose(sys.B, [[0], [0], [KV]], rtol=1e-15)
    np.testing.assert_array_equal(sys.D, [[1, 0, 0]])


def test_load_pressure_reduces_to_servo_exactly():
    lp = S.load_pressure_joint(J, C, DQ, KV, DM)
    w, z, k = S.load_pressure_to_servo(J, C, DQ, KV, DM)
    sv = S.hydraulic_servo(w, z, k)
    T = np.diag([1.0, 1.0, DM / J])  # z = (q, q', q'') = T (q, q', p_L)
    Ti = np.linalg.inv(T)
    A, B, D = (np.asarray(x) for x in lp)
    np.testing.assert_allclose(T @ A @ Ti, sv.A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(T @ B, sv.B, rtol=1e-12)
    np.testing.assert_allclose(D @ Ti, sv.D, rtol=1e-15)
    # Merritt: omega_h^2 = 4 beta Dm^2 / (V J), K = K_q / Dm (the paper's K = K_v / D_m)
    np.testing.assert_allclose(w**2, 4 * BETA * DM**2 / (V * J), rtol=1e-12)
    np.testing.assert_allclose(k, KQ / DM, rtol=1e-12)
    np.testing.assert_allclose(z, 4 * BETA * CTP / V / (2 * w), rtol=1e-12)
    # same input-output behaviour: step responses and transfer functions
    t = np.linspace(0.0, 0.3, 31)
    np.testing.assert_allclose(_step_output(lp, t), _step_output(sv, t), rtol=1e-9, atol=1e-12)
    tf_lp = scipy.signal.ss2tf(A, B, D, np.zeros((1, 1)))
    tf_sv = scipy.signal.ss2tf(*(np.asarray(x) for x in sv), np.zeros((1, 1)))
    np.testing.assert_allclose(tf_lp[1], tf_sv[1], rtol=1e-9)
    np.testing.assert_allclose(tf_lp[0], tf_sv[0], rtol=1e-9, atol=1e-6 * np.abs(tf_sv[0]).max())


def test_servo_to_load_pressure_roundtrip():
    c, dq, kv = S.servo_to_load_pressure(18.5, 0.35, 1.2, J, DM)
    w, z, k = S.load_pressure_to_servo(J, c, dq, kv, DM)
    np.testing.assert_allclose([w, z, k], [18.5, 0.35, 1.2], rtol=1e-12)
    np.testing.assert_allclose(
        S.servo_to_load_pressure(*S.load_pressure_to_servo(J, C, DQ, KV, DM), J, DM),
        [C, DQ, KV],
        rtol=1e-12,
    )


def test_acceleration_feedforward_error_form():
    err, di = S.acceleration_feedforward_error_form(2), S.double_integrator(2)
    for a, b in zip(err, di, strict=True):
        np.testing.assert_array_equal(a, b)
    # (21) q'' = u + q0'' with q0 = sin t and u = -k dq - c dq' gives the same error as (22)
    k, c = 4.0, 3.0
    dt, n = 1e-3, 2000
    x, e = np.array([0.3, 0.0]), np.array([0.3, -1.0])  # q(0) = 0.3, q0(0) = 0, q0'(0) = 1
    for i in range(n):
        t = i * dt
        dq, dqd = x[0] - math.sin(t), x[1] - math.cos(t)
        u = -k * dq - c * dqd
        x = x + dt * np.array([x[1], u - math.sin(t)])  # plant with acceleration feedforward
        e = e + dt * np.array([e[1], -k * e[0] - c * e[1]])  # error system (22)
    np.testing.assert_allclose(x - [math.sin(n * dt), math.cos(n * dt)], e, atol=5e-3)


def test_dtype_follows_parameters_and_tracing():
    assert S.hydraulic_servo(np.float32(10.0), np.float32(0.3), np.float32(1.0)).A.dtype == (
        jnp.float32
    )
    assert S.single_integrator(1.0, dtype=jnp.float32).B.dtype == jnp.float32
    assert S.load_pressure_joint(J, C, DQ, KV, DM, dtype=jnp.float32).A.dtype == jnp.float32
    # the constructors trace (value checks are skipped): jit, vmap and grad through omega_h
    f = jax.jit(lambda w: S.hydraulic_servo(w, 0.3, 1.0).A[2, 1])
    np.testing.assert_allclose(f(3.0), -9.0)
    np.testing.assert_allclose(jax.grad(f)(3.0), -6.0)
    batch = jax.vmap(S.hydraulic_servo)(jnp.array([1.0, 2.0]), jnp.full(2, 0.3), jnp.ones(2))
    assert batch.A.shape == (2, 3, 3)


@pytest.mark.parametrize(
    "args, match",
    [
        ((0.0, 0.3, 1.0), "omega_h"),
        ((-1.0, 0.3, 1.0), "omega_h"),
        ((10.0, -0.1, 1.0), "zeta"),
        ((10.0, 0.3, 0.0), "K"),
        ((10.0, 0.3, float("nan")), "K"),
        ((np.ones(2), 0.3, 1.0), "omega_h must be a scalar"),
    ],
)
def test_hydraulic_servo_errors(args, match):
    with pytest.raises(ValueError, match=match):
        S.hydraulic_servo(*args)


def test_load_pressure_errors():
    with pytest.raises(ValueError, match="J"):
        S.load_pressure_joint(0.0, C, DQ, KV, DM)
    with pytest.raises(ValueError, match="Dm"):
        S.load_pressure_joint(J, C, DQ, KV, 0.0)
    with pytest.raises(ValueError, match="opposite signs"):
        S.load_pressure_to_servo(J, C, -DQ, KV, DM)
    with pytest.raises(ValueError, match="K"):
        S.single_integrator(0.0)
