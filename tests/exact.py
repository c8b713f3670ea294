"""Exact NumPy/SciPy references shared by the solver tests (independent of lqtjax's code)."""

import numpy as np
import scipy.linalg


def zoh_np(A, B, dt):
    """Zero-order hold by SciPy's expm of the block matrix."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def foh_maps(A, B, h):
    """Exact step of x' = A x + B u for u linear on [0, h]: x1 = Ad x0 + G0 u0 + G1 u1."""
    n, m = B.shape
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n], M[:n, n:n + m] = A * h, B * h
    M[n:n + m, n + m:] = np.eye(m)
    E = scipy.linalg.expm(M)
    Ad, Gb, Gc = E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
    return Ad, Gb - Gc, Gc  # u(s) = u0 + (u1 - u0) s / h


class QP:
    """The stacked problem: x = Phi x0 + Gamma U, J(U) = 1/2 U'HU - g'U + c."""

    def __init__(self, A, B, D, Q, P, S, r, x0, dt):
        n, m = B.shape
        Ad, Bd = zoh_np(A, B, dt)
        Nn = r.shape[0] - 1
        Phi = np.zeros(((Nn + 1) * n, n))
        Gam = np.zeros(((Nn + 1) * n, Nn * m))
        Ak = np.eye(n)
        for k in range(Nn + 1):
            Phi[k * n:(k + 1) * n] = Ak
            Ak = Ad @ Ak
            for j in range(k):
                Gam[k * n:(k + 1) * n, j * m:(j + 1) * m] = (
                    np.linalg.matrix_power(Ad, k - 1 - j) @ Bd)
        Dbig = np.kron(np.eye(Nn + 1), D)
        Wy = scipy.linalg.block_diag(*([dt * Q] * Nn + [S]))
        Wu = np.kron(np.eye(Nn), dt * P)
        DG = Dbig @ Gam
        self.H = DG.T @ Wy @ DG + Wu
        resid0 = r.reshape(-1) - Dbig @ Phi @ x0  # e when U = 0
        self.g = DG.T @ Wy @ resid0
        self.c = 0.5 * resid0 @ Wy @ resid0
        self.U = np.linalg.solve(self.H, self.g).reshape(Nn, m)
        self.x = (Phi @ x0 + Gam @ self.U.reshape(-1)).reshape(Nn + 1, n)
        self.J = self.c - 0.5 * self.g @ self.U.reshape(-1)
        self.Ad, self.Bd = Ad, Bd


def tv_kkt(A, B, c, D, Q, P, S_N, r, x0, u_ref):
    """The time-varying discrete LQT as one dense KKT solve (one problem, no batch axes).

    ``x_{k+1} = A_k x_k + B_k u_k + c_k``; ``J = 1/2 sum_{k<N} (e_k'Q_k e_k + v_k'P_k v_k)
    + 1/2 e_N'S_N e_N``, ``e_k = D_k x_k - r_k``, ``v_k = u_k - u_ref_k``. Shapes: A (N, n, n),
    B (N, n, m), c (N, n), D (N+1, p, n), Q (N, p, p), P (N, m, m), S_N (p, p), r (N+1, p),
    x0 (n,), u_ref (N, m). Variables z = (x_0..x_N, u_0..u_{N-1}); the constraints x_0 = x0 and
    the dynamics, with multipliers. Returns ``(x (N+1, n), u (N, m), J)``.
    """
    N, n, m = B.shape
    nx, nz = (N + 1) * n, (N + 1) * n + N * m
    H, g = np.zeros((nz, nz)), np.zeros(nz)
    for k in range(N + 1):
        Wk = S_N if k == N else Q[k]
        H[k * n:(k + 1) * n, k * n:(k + 1) * n] = D[k].T @ Wk @ D[k]
        g[k * n:(k + 1) * n] = -D[k].T @ Wk @ r[k]
    for k in range(N):
        iu = slice(nx + k * m, nx + (k + 1) * m)
        H[iu, iu] = P[k]
        g[iu] = -P[k] @ u_ref[k]
    C, d = np.zeros((nx, nz)), np.zeros(nx)
    C[:n, :n], d[:n] = np.eye(n), x0
    for k in range(N):
        rows = slice((k + 1) * n, (k + 2) * n)
        C[rows, (k + 1) * n:(k + 2) * n] = np.eye(n)
        C[rows, k * n:(k + 1) * n] = -A[k]
        C[rows, nx + k * m:nx + (k + 1) * m] = -B[k]
        d[rows] = c[k]
    K = np.block([[H, C.T], [C, np.zeros((nx, nx))]])
    rhs = np.concatenate([-g, d])
    z = np.linalg.solve(K, rhs)
    z = z + np.linalg.solve(K, rhs - K @ z)  # one step of iterative refinement
    x, u = z[:nx].reshape(N + 1, n), z[nx:nz].reshape(N, m)
    e = np.einsum("kpn,kn->kp", D, x) - r
    v = u - u_ref
    J = 0.5 * (np.einsum("ki,kij,kj->", e[:N], Q, e[:N]) + np.einsum("ki,kij,kj->", v, P, v)
               + e[N] @ S_N @ e[N])
    return x, u, J
