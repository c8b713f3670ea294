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
