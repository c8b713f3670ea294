"""The adjoint h of (17)-(18) against closed forms and the value function.

* §6, (39)-(43): the single integrator z' = K v with Q = Kp^2, P = 1, t_f -> inf gives
  v = -Kp z - K h and h' = K Kp h + Kp^2 r, h(t_f) = 0; for a piecewise-linear r the backward
  solution is an exact integral of exp(-a s) (a + b s).
* §4, (34)-(38): the double integrator with the closed-form gains; h from (35)-(36) stepped
  exactly (matrix exponential, input linear between samples), u from (34).
* The value function V(x0) = 1/2 x0'R0 x0 + h0'x0 + w0: dJ*/dx0 = R0 x0 + h0, with J* from a
  stacked QP (discrete) and from the solver's own quadrature (continuous).
"""

import numpy as np
from exact import QP, foh_maps

import lqtjax as lqt

KNOTS = np.array([0.0, 0.5, 0.7, 1.0])
VALUES = np.array([0.1, 0.35, -0.2, -0.1])


def ref_at(t):
    return np.interp(t, KNOTS, VALUES)


def exp_linear_integral(t, a, t_f):
    """I(t) = int_t^{t_f} exp(-a (s - t)) r(s) ds for the piecewise-linear r, exactly."""
    out = np.zeros_like(t)
    for s0, s1, r0, r1 in zip(KNOTS[:-1], KNOTS[1:], VALUES[:-1], VALUES[1:], strict=True):
        beta = (r1 - r0) / (s1 - s0)
        alpha = r0 - beta * s0
        lo, hi = np.clip(np.maximum(t, s0), None, t_f), min(s1, t_f)
        lo = np.minimum(lo, hi)

        def F(s, t=t, alpha=alpha, beta=beta):  # antiderivative in s
            return -np.exp(-a * (s - t)) * ((alpha + beta * s) / a + beta / a**2)

        out += F(hi) - F(lo)
    return out


def test_single_integrator_adjoint_42_43():
    K, Kp, dt, t_f = 2.0, 20.0, 1e-3, 1.0
    t = dt * np.arange(round(t_f / dt) + 1)
    r = ref_at(t)[:, None]
    sol = lqt.solve(lqt.systems.single_integrator(K), lqt.Weights(Kp**2, 1.0), r, dt,
                    np.array([0.1]), horizon="infinite_paper")
    np.testing.assert_allclose(sol.G[:, 0, 0], -Kp, rtol=1e-12)  # (41): v = -Kp z1 - K h1
    a = K * Kp
    h_exact = -Kp**2 * exp_linear_integral(t, a, t_f)  # (42)-(43)
    err = np.abs(np.asarray(sol.h[:, 0]) - h_exact).max() / np.abs(h_exact).max()
    assert err < 1e-10, err  # the exact continuous scheme
    np.testing.assert_allclose(sol.u[:, 0], -Kp * sol.x[:, 0] - K * sol.h[:, 0], rtol=1e-12,
                               atol=1e-12)
    # the steady-state error on the ramp is removed (§6; proportional feedback alone leaves
    # e = r'/(K Kp) = 6e-3, eq. (45)): e ~ 0 once clear of the corner's preview, exp(-a (0.5 - t))
    e = np.abs(np.asarray(sol.y[:, 0]) - r[:, 0])
    assert e[t <= 0.15].max() < 1e-6, e[t <= 0.15].max()
    assert e[(t > 0.45) & (t < 0.55)].max() > 1e-3  # ... and the corner is rounded


def test_double_integrator_adjoint_35_38():
    q, p, dt, t_f = 1e4, 1.0, 1e-3, 1.0
    g1, g2 = -np.sqrt(q / p), -np.sqrt(2 * np.sqrt(q / p))
    t = dt * np.arange(round(t_f / dt) + 1)
    r = ref_at(t)
    x0 = np.array([0.0, 0.5])
    sol = lqt.solve(lqt.systems.double_integrator(1), lqt.Weights(q, p), r[:, None], dt, x0,
                    horizon="infinite_paper")
    # (35)-(36): h' = M h + N r; backward in tau = t_f - t: dh/dtau = -M h - N r
    M = np.array([[0.0, -g1], [-1.0, -g2]])
    Nv = np.array([[q], [0.0]])
    Ad, G0, G1 = foh_maps(-M, -Nv, dt)
    h = np.zeros((len(t), 2))  # (38) and h1(t_f) = 0 for t_f -> inf
    for k in range(len(t) - 2, -1, -1):
        h[k] = Ad @ h[k + 1] + G0 @ r[k + 1:k + 2] + G1 @ r[k:k + 1]
    err = np.abs(np.asarray(sol.h) - h).max() / np.abs(h).max()
    assert err < 1e-9, err
    u34 = g1 * sol.x[:, 0] + g2 * sol.x[:, 1] - sol.h[:, 1] / p  # (34)
    np.testing.assert_allclose(sol.u[:, 0], u34, rtol=1e-10, atol=1e-10 * np.abs(u34).max())


# ------------------------------------------------------------------ value function gradient
N_STATES, N_INPUTS, N_OUTPUTS, DT, N = 4, 2, 3, 0.05, 40  # as tests/test_solve_discrete.py


def qp_value(A, B, D, Q, P, S, r, x0, dt):
    """min_u J_d of the stacked problem."""
    return QP(A, B, D, Q, P, S, r, x0, dt).J


def test_discrete_value_gradient_is_R0_x0_plus_h0():
    rng = np.random.default_rng(21)
    n, m, p = N_STATES, N_INPUTS, N_OUTPUTS
    A, B, D = 0.8 * rng.standard_normal((n, n)), rng.standard_normal((n, m)), \
        rng.standard_normal((p, n))
    Q, P, S = np.diag(rng.uniform(1, 5, p)), np.diag(rng.uniform(0.1, 1, m)), np.eye(p)
    r = np.cumsum(rng.standard_normal((N + 1, p)), axis=0) * 0.2
    x0 = rng.standard_normal(n)
    sol = lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(Q, P, S), r, DT, x0,
                    method="discrete")
    grad = np.array([(qp_value(A, B, D, Q, P, S, r, x0 + 1e-3 * e, DT)
                      - qp_value(A, B, D, Q, P, S, r, x0 - 1e-3 * e, DT)) / 2e-3
                     for e in np.eye(n)])
    want = np.asarray(sol.R[0]) @ x0 + np.asarray(sol.h[0])
    np.testing.assert_allclose(want, grad, rtol=1e-7, atol=1e-7 * np.abs(grad).max())
    np.testing.assert_allclose(qp_value(A, B, D, Q, P, S, r, x0, DT), sol.cost, rtol=1e-9)


def test_continuous_value_gradient_is_R0_x0_plus_h0():
    # the grid and plant of tests/test_solve_continuous.py (double integrator case)
    dt, t_f = 1e-3, 1.6
    t = dt * np.arange(round(t_f / dt) + 1)
    r = np.stack([np.interp(t, [0.0, 0.3, 0.8, 1.2, 1.5, 2.0], v)
                  for v in ([0.0, 0.3, 0.3, -0.1, 0.0, 0.0], [0.0, 0.0, 0.5, 0.7, 0.2, 0.2])], -1)
    system, W = lqt.systems.double_integrator(2), lqt.Weights(1e4, 1.0, 0.0)
    x0 = np.array([0.02, -0.01, 0.3, 0.1])

    # one batched solve: x0, then x0 +- 1e-3 e_i (J is quadratic in x0: central differences
    # are exact to rounding); the batch shares R and each reference's h equals the single one's
    x0s = np.concatenate([x0[None], x0 + 1e-3 * np.eye(4), x0 - 1e-3 * np.eye(4)])
    sol = lqt.solve(system, W, np.broadcast_to(r, (len(x0s), *r.shape)), dt, x0s)
    J = np.asarray(sol.cost)
    grad = (J[1:5] - J[5:]) / 2e-3
    want = np.asarray(sol.R[0]) @ x0 + np.asarray(sol.h[0, 0])
    np.testing.assert_allclose(want, grad, rtol=1e-7, atol=1e-7 * np.abs(grad).max())
