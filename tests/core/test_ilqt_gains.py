"""``lqtjax.core.ilqt_gains.feedback_gains``: the LQR gains along an iLQT trajectory.

Oracle: the dense tail QP of the LQ model of the deviations, built from central finite
differences of the step and output functions (NumPy, independent of ``jax.jacfwd`` and of the
Riccati pass): for each k, the optimal first input of the problem from ``dx_k`` is ``K_k dx_k``.
Also: a linear plant's gains against ``lqt.solve_tv``'s, ``ILQTSolution.K`` at a converged
solution, float32, batches, bad input.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core import ilqt as I
from lqtjax.core.ilqt_gains import feedback_gains

DT, N = 0.05, 8
PEND = lqt.nonlinear.pendulum(DT)
ARM = lqt.nonlinear.two_link_arm(DT)


def _out(x):  # a nonlinear output: the pendulum's bob position and its angular rate
    return jnp.stack([jnp.sin(x[0]), -jnp.cos(x[0]), x[1]])


def _fd(fn, z, h=1e-6):
    """Central differences of ``fn`` at ``z`` (NumPy), ``(out, len(z))``."""
    z = np.asarray(z, float)
    cols = [(np.asarray(fn(z + h * e)) - np.asarray(fn(z - h * e))) / (2 * h)
            for e in np.eye(z.size)]
    return np.stack(cols, -1)


def dense_gains(step, out, Q, P, S, x, u):
    """``K (N, m, n)`` by dense tail QPs of the finite-difference LQ model (module docstring).

    ``Q (N+1, p, p)`` (Q_N joins S), ``P (N, m, m)``, ``S (p, p)``; ``out(x) -> y``.
    """
    n, m = x.shape[1], u.shape[1]
    A = [_fd(lambda z, k=k: step(z, u[k]), x[k]) for k in range(N)]
    B = [_fd(lambda z, k=k: step(x[k], z), u[k]) for k in range(N)]
    C = [_fd(out, x[k]) for k in range(N + 1)]
    W = [C[k].T @ Q[k] @ C[k] for k in range(N)] + [C[N].T @ (S + Q[N]) @ C[N]]
    K = []
    for j in range(N):
        T = N - j  # inputs du_j .. du_{N-1}
        F, G = np.eye(n), np.zeros((n, T * m))  # dx_i = F dx_j + G du
        H, L = np.zeros((T * m, T * m)), np.zeros((T * m, n))
        for i in range(j, N + 1):
            H += G.T @ W[i] @ G
            L += G.T @ W[i] @ F
            if i < N:
                s = slice((i - j) * m, (i - j + 1) * m)
                H[s, s] += P[i]
                F, G = A[i] @ F, A[i] @ G
                G[:, s] += B[i]
        K.append(-np.linalg.solve(H, L)[:m])
    return np.stack(K)


def _trajectory(step, n, m, seed):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (N, m))
    x = [rng.uniform(-1, 1, n)]
    for k in range(N):
        x.append(np.asarray(step(jnp.asarray(x[-1]), jnp.asarray(u[k]))))
    return np.stack(x), u


def test_pendulum_nonlinear_output_against_dense_fd():
    """Nonlinear step and output, Q per step with Q_N, P per step: K to 1e-6."""
    x, u = _trajectory(PEND, 2, 1, 0)
    rng = np.random.default_rng(1)
    Q = np.stack([np.diag(rng.uniform(1, 10, 3)) for _ in range(N + 1)])
    P = rng.uniform(0.01, 0.1, (N, 1, 1))
    S = np.diag([50.0, 50.0, 1.0])
    K = feedback_gains(PEND, lqt.Weights(Q, P, S), x, u, output=_out)
    want = dense_gains(PEND, _out, Q, P, S, x, u)
    assert K.shape == (N, 1, 2)
    np.testing.assert_allclose(K, want, rtol=1e-6, atol=1e-6 * np.abs(want).max())


def test_arm_linear_output_against_dense_fd():
    """The 2-link arm, y = D x (joint positions), scalar weights, S = None."""
    x, u = _trajectory(ARM, 4, 2, 2)
    D = np.eye(2, 4)
    K = feedback_gains(ARM, lqt.Weights(Q=100.0, P=0.01, S=None), x, u, output=D)
    want = dense_gains(ARM, lambda z: D @ z, np.broadcast_to(100.0 * np.eye(2), (N + 1, 2, 2))
                       * (np.arange(N + 1) < N)[:, None, None],
                       np.broadcast_to(0.01 * np.eye(2), (N, 2, 2)), np.zeros((2, 2)), x, u)
    np.testing.assert_allclose(K, want, rtol=1e-6, atol=1e-6 * np.abs(want).max())


def test_linear_plant_equals_solve_tv_gains():
    """A linear step's gains are the time-varying LQT's (solve_tv's feedback), to 1e-12."""
    rng = np.random.default_rng(3)
    n, m = 3, 2
    A, B = np.eye(n) + 0.1 * rng.standard_normal((n, n)), rng.standard_normal((n, m))
    W = lqt.Weights(Q=np.diag([3.0, 1.0, 2.0]), P=np.diag([0.1, 0.2]), S=np.eye(n))
    x, u = _trajectory(lambda x, u: A @ x + B @ u, n, m, 4)
    K = feedback_gains(lambda x, u: A @ x + B @ u, W, x, u)
    sol = lqt.solve_tv(lqt.TVSystem(np.broadcast_to(A, (N, n, n)), np.broadcast_to(B, (N, n, m)),
                                    np.eye(n)), W, np.zeros((N + 1, n)), np.zeros(n))
    np.testing.assert_allclose(K, sol.K, rtol=1e-12, atol=1e-12)


def test_batch_float32_and_ilqt_solution_K():
    """A batch of two converged pendulum solves: per-path gains equal the one-by-one ones,
    ``ILQTSolution.K`` (the last LQ step's, linearised one iterate earlier) agrees to 1e-5, and
    float32 gains stay float32 within 1e-3 of float64."""
    t = np.linspace(0, 1, N + 1)
    r = np.stack([np.stack([a * np.sin(np.pi * t), a * np.pi * np.cos(np.pi * t)], -1)
                  for a in (1.0, 2.0)])
    W = lqt.Weights(Q=np.diag([10.0, 0.1]), P=0.01, S=np.diag([100.0, 1.0]))
    sol = lqt.ilqt(PEND, W, r, np.zeros((2, 2)), np.zeros((N, 1)))
    np.testing.assert_array_equal(sol.status, I.CONVERGED)
    K = feedback_gains(PEND, W, sol.x, sol.u)
    assert K.shape == (2, N, 1, 2)
    np.testing.assert_allclose(K[1], feedback_gains(PEND, W, sol.x[1], sol.u[1]), rtol=1e-13)
    np.testing.assert_allclose(K, sol.K, rtol=1e-5, atol=1e-5 * np.abs(K).max())
    W32 = lqt.Weights(*(np.asarray(w, np.float32) for w in W))
    K32 = feedback_gains(PEND, W32, sol.x.astype(jnp.float32), sol.u.astype(jnp.float32))
    assert K32.dtype == jnp.float32
    np.testing.assert_allclose(K32, K, rtol=1e-3, atol=1e-3 * np.abs(K).max())


def test_bad_input():
    x, u = np.zeros((N + 1, 2)), np.zeros((N, 1))
    W = lqt.Weights(Q=1.0, P=1.0)
    with pytest.raises(ValueError, match=r"u must have shape \(8, m\)"):
        feedback_gains(PEND, W, x, np.zeros((N + 1, 1)))
    with pytest.raises(ValueError, match=r"x must have shape"):
        feedback_gains(PEND, W, np.zeros(2), u)
    with pytest.raises(ValueError, match=r"step\(x, u\) must return the next state"):
        feedback_gains(lambda x, u: x[:1], W, x, u)
    with pytest.raises(ValueError, match="shared by the batch"):
        feedback_gains(PEND, lqt.Weights(Q=np.ones((3, N, 2, 2)), P=1.0), x, u)
    with pytest.raises(ValueError, match="mu must be"):
        feedback_gains(PEND, W, x, u, mu=-1.0)
    with pytest.raises(TypeError, match="weights must be"):
        feedback_gains(PEND, (1.0, 1.0, None), x, u)
    with pytest.raises(ValueError, match=r"output\(x\) must return"):
        feedback_gains(PEND, W, x, u, output=lambda x: x[0])
