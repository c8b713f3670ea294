"""A plain SciPy solve of the continuous LQT problem (15)-(19), the benchmark's baseline.

What a user without lqtjax would write: ``solve_ivp`` backward for R (15)-(16), backward for h
(17)-(18) with r linear between samples, forward for x (19), one reference at a time.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp


def solve_one(A, B, D, Q, P, S, reference, dt, x0, rtol=1e-8, atol=1e-10):
    """Solve one reference ``(N+1, p)``; returns ``(t, x (N+1, n), u (N+1, m))``."""
    A, B, D, Q, P, S = (np.asarray(a, float) for a in (A, B, D, Q, P, S))
    reference = np.asarray(reference, float)
    n = A.shape[0]
    N = reference.shape[0] - 1
    t = dt * np.arange(N + 1)
    tf = t[-1]
    BPB = B @ np.linalg.solve(P, B.T)
    Qx = D.T @ Q @ D
    Pinv_Bt = np.linalg.solve(P, B.T)

    def r_of(s):
        return np.array([np.interp(s, t, reference[:, j]) for j in range(reference.shape[1])])

    def riccati(s, R):  # (15)
        R = R.reshape(n, n)
        return (-R @ A - A.T @ R + R @ BPB @ R - Qx).ravel()

    R_sol = solve_ivp(riccati, (tf, 0.0), (D.T @ S @ D).ravel(), rtol=rtol, atol=atol,
                      dense_output=True)

    def gain(s):
        return -Pinv_Bt @ R_sol.sol(s).reshape(n, n)

    def adjoint(s, h):  # (17)
        return -(A + B @ gain(s)).T @ h + D.T @ Q @ r_of(s)

    h_sol = solve_ivp(adjoint, (tf, 0.0), -D.T @ S @ reference[-1], rtol=rtol, atol=atol,
                      dense_output=True, max_step=10 * dt)

    def forward(s, x):  # (19)
        return (A + B @ gain(s)) @ x - B @ Pinv_Bt @ h_sol.sol(s)

    x_sol = solve_ivp(forward, (0.0, tf), np.asarray(x0, float), rtol=rtol, atol=atol,
                      t_eval=t, max_step=10 * dt)
    x = x_sol.y.T
    u = np.stack([gain(s) @ xs - Pinv_Bt @ h_sol.sol(s) for s, xs in zip(t, x, strict=True)])
    return t, x, u
