"""The Riccati pass against independent references.

* the paper's §4 closed forms g1 = -sqrt(q/p), g2 = -sqrt(2 sqrt(q/p)) (long horizon);
* SciPy's CARE / DARE (infinite horizon, and the t_0 limit of the discrete finite horizon);
* the paper's scalar Riccati equations (28)-(32) integrated by SciPy (time-varying R, S != 0);
* a plain NumPy Riccati difference recursion in the textbook (non-Joseph) form.
"""

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from exact import zoh_np

import lqtjax as lqt

Q_PAPER, P_PAPER = 1e4, 1.0
G1 = -np.sqrt(Q_PAPER / P_PAPER)
G2 = -np.sqrt(2.0 * np.sqrt(Q_PAPER / P_PAPER))


def dare_gain(X, Ad, Bd, Pd):
    return -np.linalg.solve(Pd + Bd.T @ X @ Bd, Bd.T @ X @ Ad)


def random_problem(n, m, p, seed, uncontrollable_stable=0):
    """Random (A, B, D, Q, P, S); the last ``uncontrollable_stable`` states are stable and not
    reachable from u (stabilisable but not controllable)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    k = uncontrollable_stable
    if k:
        A[n - k:, : n - k] = 0.0
        A[n - k:, n - k:] = -np.eye(k) - 0.3 * np.triu(rng.standard_normal((k, k)), 1)
        B[n - k:] = 0.0
    D = rng.standard_normal((p, n))
    L = rng.standard_normal((p, p))
    Q = L @ L.T + 0.5 * np.eye(p)
    M = rng.standard_normal((m, m))
    P = M @ M.T + 0.5 * np.eye(m)
    Ls = rng.standard_normal((p, p))
    S = Ls @ Ls.T
    return A, B, D, Q, P, S


# ------------------------------------------------------------------ §4 closed forms
@pytest.fixture(scope="module")
def long_horizon():
    """Double integrator, q = 1e4, p = 1, s = 0, t_f = 10 s."""
    system = lqt.systems.double_integrator(1)
    dt, N = 5e-3, 2000
    W = lqt.Weights(Q_PAPER, P_PAPER, 0.0)
    r = np.zeros((N + 1, 1))
    return {m: lqt.solve(system, W, r, dt, method=m) for m in ("continuous", "discrete")}, dt


def test_continuous_gains_equal_paper_closed_form(long_horizon):
    sols, _ = long_horizon
    G0 = np.asarray(sols["continuous"].G[0])
    np.testing.assert_allclose(G0, [[G1, G2]], rtol=1e-8)
    # the gain stays at the closed form until about a settling time before t_f
    np.testing.assert_allclose(sols["continuous"].G[:1000],
                               np.broadcast_to([[G1, G2]], (1000, 1, 2)), rtol=1e-8)
    np.testing.assert_allclose(sols["continuous"].G[-1], 0.0, atol=0)  # S = 0


def test_discrete_gains_equal_scipy_dare(long_horizon):
    sols, dt = long_horizon
    A, B, D = (np.asarray(a) for a in lqt.systems.double_integrator(1))
    Ad, Bd = zoh_np(A, B, dt)
    X = scipy.linalg.solve_discrete_are(Ad, Bd, dt * D.T @ (Q_PAPER * D), dt * np.eye(1) * P_PAPER)
    np.testing.assert_allclose(sols["discrete"].G[0], dare_gain(X, Ad, Bd, dt * P_PAPER), rtol=1e-8)
    np.testing.assert_allclose(sols["discrete"].R[0], X, rtol=1e-8)
    # and it is the sampled version of the paper's gains (first order in dt: 3.5% at 5 ms)
    np.testing.assert_allclose(sols["discrete"].G[0], [[G1, G2]], rtol=0.05)


# ------------------------------------------------------------------ infinite horizon
INFINITE_CASES = [  # (n, m, p, seed, uncontrollable stable states); one shape: one compilation
    (6, 3, 4, 2, 0),
    (6, 3, 4, 3, 2),
    (6, 3, 4, 5, 3),
]


@pytest.mark.parametrize(("n", "m", "p", "seed", "unc"), INFINITE_CASES)
def test_infinite_horizon_equals_scipy_are(n, m, p, seed, unc):
    A, B, D, Q, P, S = random_problem(n, m, p, seed, unc)
    system = lqt.LinearSystem(A, B, D)
    W = lqt.Weights(Q, P, S)
    dt, N = 0.01, 4
    r = np.zeros((N + 1, p))
    Qx = D.T @ Q @ D

    sol = lqt.solve(system, W, r, dt, method="continuous", horizon="infinite")
    X = scipy.linalg.solve_continuous_are(A, B, Qx, P)
    scale = np.abs(X).max()
    np.testing.assert_allclose(sol.R, np.broadcast_to(X, (N + 1, n, n)), rtol=1e-8,
                               atol=1e-8 * scale)
    np.testing.assert_allclose(sol.G[0], -np.linalg.solve(P, B.T @ X), rtol=1e-8,
                               atol=1e-8 * scale)
    assert np.linalg.eigvals(A + B @ np.asarray(sol.G[0])).real.max() < 0

    sol = lqt.solve(system, W, r, dt, method="discrete", horizon="infinite")
    Ad, Bd = zoh_np(A, B, dt)
    Xd = scipy.linalg.solve_discrete_are(Ad, Bd, dt * Qx, dt * P)
    scale = np.abs(Xd).max()
    np.testing.assert_allclose(sol.R, np.broadcast_to(Xd, (N + 1, n, n)), rtol=1e-8,
                               atol=1e-8 * scale)
    np.testing.assert_allclose(sol.G[0], dare_gain(Xd, Ad, Bd, dt * P), rtol=1e-8,
                               atol=1e-8 * np.abs(sol.G[0]).max())
    assert np.abs(np.linalg.eigvals(Ad + Bd @ np.asarray(sol.G[0]))).max() < 1


# ------------------------------------------------------------------ time-varying R
def test_continuous_R_equals_paper_scalar_riccati_28_32():
    """r11, r12, r22 from (28)-(30) with r11(t_f) = s, r12(t_f) = r22(t_f) = 0 (31)-(32)."""
    q, p, s = 400.0, 2.0, 50.0
    dt, N = 5e-3, 2000  # the grid of ``long_horizon`` (one compilation)
    t_f = dt * N

    def rhs(t, y):
        r11, r12, r22 = y
        return [r12**2 / p - q, -r11 + r12 * r22 / p, -2 * r12 + r22**2 / p]

    t = dt * np.arange(N + 1)
    ivp = scipy.integrate.solve_ivp(rhs, (t_f, 0.0), [s, 0.0, 0.0], method="DOP853",
                                    t_eval=t[::-1], rtol=1e-13, atol=1e-12)
    r11, r12, r22 = ivp.y[:, ::-1]
    R_ref = np.stack([np.stack([r11, r12], -1), np.stack([r12, r22], -1)], -2)

    sol = lqt.solve(lqt.systems.double_integrator(1), lqt.Weights(q, p, s),
                    np.zeros((N + 1, 1)), dt)
    err = np.abs(np.asarray(sol.R) - R_ref).max() / np.abs(R_ref).max()
    assert err < 1e-8, err  # RK4, 4th order: 3.5e-9 measured at dt = 5 ms
    np.testing.assert_allclose(sol.G[:, 0, 0], -r12 / p, rtol=1e-7, atol=1e-9 * np.abs(r12).max())
    np.testing.assert_allclose(sol.G[:, 0, 1], -r22 / p, rtol=1e-7, atol=1e-9 * np.abs(r22).max())
    np.testing.assert_array_equal(sol.R, np.swapaxes(sol.R, -1, -2))


def test_discrete_R_equals_textbook_recursion():
    """R_k = Qd + Ad'R Ad - Ad'R Bd (Pd + Bd'R Bd)^-1 Bd'R Ad, R_N = D'SD (NumPy loop)."""
    n, m, p = 4, 2, 3
    A, B, D, Q, P, S = random_problem(n, m, p, seed=7)
    A *= 0.5
    dt, N = 0.05, 40
    Ad, Bd = zoh_np(A, B, dt)
    Qd, Pd = dt * D.T @ Q @ D, dt * P
    R = [D.T @ S @ D]
    G = []
    for _ in range(N):
        Rn = R[0]
        K = np.linalg.solve(Pd + Bd.T @ Rn @ Bd, Bd.T @ Rn @ Ad)
        R.insert(0, Qd + Ad.T @ Rn @ Ad - Ad.T @ Rn @ Bd @ K)
        G.insert(0, -K)
    R, G = np.array(R), np.array([*G, G[-1]])
    sol = lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(Q, P, S), np.zeros((N + 1, p)), dt,
                    method="discrete")
    np.testing.assert_allclose(sol.R, R, rtol=1e-10, atol=1e-10 * np.abs(R).max())
    np.testing.assert_allclose(sol.G, G, rtol=1e-10, atol=1e-10 * np.abs(G).max())
