"""method="discrete" against a direct stacked least-squares (QP) solve of the same problem.

J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k' Q e_k + u_k' P u_k), x_{k+1} = Ad x_k + Bd u_k
with the exact zero-order hold (Ad, Bd) computed here by SciPy. Decision variables u_0..u_{N-1},
x = Phi x0 + Gamma u; the optimum solves the normal equations.
"""

import numpy as np
import pytest
from exact import QP

import lqtjax as lqt

# shared with tests/test_riccati.py::test_discrete_R_equals_textbook_recursion (one compilation)
N_STATES, N_INPUTS, N_OUTPUTS, DT, N = 4, 2, 3, 0.05, 40


def random_problem(seed):
    n, m, p = N_STATES, N_INPUTS, N_OUTPUTS
    rng = np.random.default_rng(seed)
    A = 0.8 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    D = rng.standard_normal((p, n))
    L = rng.standard_normal((p, p))
    Q = 5.0 * (L @ L.T) + np.eye(p)
    M = rng.standard_normal((m, m))
    P = 0.1 * (M @ M.T) + 0.1 * np.eye(m)
    Ls = rng.standard_normal((p, p))
    S = 3.0 * Ls @ Ls.T
    r = np.cumsum(rng.standard_normal((N + 1, p)), axis=0) * 0.3 + np.sin(
        np.linspace(0, 4, N + 1))[:, None]
    x0 = rng.standard_normal(n)
    return A, B, D, Q, P, S, r, x0


def simulate(Ad, Bd, x0, U):
    """x_0..x_N for controls U (N, m) held over each step; batched over leading axes of U."""
    x = [np.broadcast_to(x0, (*U.shape[:-2], x0.shape[0]))]
    for k in range(U.shape[-2]):
        x.append(x[-1] @ Ad.T + U[..., k, :] @ Bd.T)
    return np.stack(x, axis=-2)


def cost_d(D, Q, P, S, r, x, U, dt):
    e = r - x @ D.T
    run = np.einsum("...ki,ij,...kj->...", e[..., :-1, :], Q, e[..., :-1, :])
    run = run + np.einsum("...ki,ij,...kj->...", U, P, U)
    return 0.5 * dt * run + 0.5 * np.einsum("...i,ij,...j->...", e[..., -1, :], S, e[..., -1, :])


@pytest.fixture(scope="module")
def problem():
    A, B, D, Q, P, S, r, x0 = random_problem(seed=11)
    sol = lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(Q, P, S), r, DT, x0,
                    method="discrete")
    qp = QP(A, B, D, Q, P, S, r, x0, DT)
    return dict(A=A, B=B, D=D, Q=Q, P=P, S=S, r=r, x0=x0, sol=sol, qp=qp)


def test_equals_stacked_qp(problem):
    sol, qp = problem["sol"], problem["qp"]
    u_scale, x_scale = np.abs(qp.U).max(), np.abs(qp.x).max()
    err_u = np.abs(np.asarray(sol.u[:-1]) - qp.U).max() / u_scale
    err_x = np.abs(np.asarray(sol.x) - qp.x).max() / x_scale
    assert err_u < 1e-8 and err_x < 1e-8, (err_u, err_x)
    np.testing.assert_allclose(sol.cost, qp.J, rtol=1e-9)
    # the QP's value is also the cost of its own trajectory (sanity of the reference)
    np.testing.assert_allclose(cost_d(problem["D"], problem["Q"], problem["P"], problem["S"],
                                      problem["r"], qp.x, qp.U, DT), qp.J, rtol=1e-10)


def test_documented_conventions(problem):
    sol, qp = problem["sol"], problem["qp"]
    np.testing.assert_array_equal(sol.u[-1], sol.u[-2])  # u[N] repeats u[N-1]
    np.testing.assert_array_equal(sol.G[-1], sol.G[-2])  # G[N] repeats G[N-1]
    np.testing.assert_allclose(sol.t, DT * np.arange(N + 1), rtol=1e-15)
    np.testing.assert_allclose(sol.y, np.asarray(sol.x) @ problem["D"].T, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(sol.x[0], problem["x0"], rtol=0, atol=0)
    # the trajectory is the exact ZOH simulation of the control
    x_sim = simulate(qp.Ad, qp.Bd, problem["x0"], np.asarray(sol.u[:-1]))
    np.testing.assert_allclose(sol.x, x_sim, rtol=1e-10, atol=1e-10 * np.abs(x_sim).max())
    # u = G x + feedforward
    ff = np.asarray(lqt.feedforward(sol))
    np.testing.assert_allclose(np.einsum("kmn,kn->km", sol.G, sol.x) + ff, sol.u, rtol=1e-12,
                               atol=1e-12 * np.abs(qp.U).max())


def test_random_perturbations_never_lower_cost(problem):
    """J_d(u* + eps d) - J_d(u*) = eps^2/2 d'Hd >= 0 for every direction d (exact ZOH sims)."""
    sol, qp = problem["sol"], problem["qp"]
    D, Q, P, S, r, x0 = (problem[k] for k in ("D", "Q", "P", "S", "r", "x0"))
    u_opt = np.asarray(sol.u[:-1])
    J_opt = float(sol.cost)
    rng = np.random.default_rng(0)
    d = rng.standard_normal((64, N, N_INPUTS))
    d[:16] = np.cumsum(d[:16], axis=1) / np.sqrt(N)  # smooth-ish directions too
    d[16:20] = 0.0
    d[16:20, rng.integers(0, N, 4), 0] = 1.0  # single-sample kicks
    for eps in (1e-1, 1e-2, 1e-3):
        U = u_opt + eps * np.abs(u_opt).max() * d / np.abs(d).max(axis=(1, 2), keepdims=True)
        J = cost_d(D, Q, P, S, r, simulate(qp.Ad, qp.Bd, x0, U), U, DT)
        assert np.all(J > J_opt), (eps, (J - J_opt).min())
        dU = (U - u_opt).reshape(len(U), -1)
        predicted = 0.5 * np.einsum("bi,ij,bj->b", dU, qp.H, dU)
        # no first-order term: the increase is the (independent) quadratic form of the QP
        np.testing.assert_allclose(J - J_opt, predicted, rtol=1e-4 if eps < 1e-2 else 1e-6)
