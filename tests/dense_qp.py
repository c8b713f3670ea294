"""The constrained LQT (lqtjax.constrained) written out as a dense QP in u and solved by a
primal-dual interior point method in numpy (float64): the oracle of tests/constrained and
tests/mjx/test_torque_limits.py. Independent of lqtjax's code (exact ZOH from SciPy)."""

from types import SimpleNamespace

import numpy as np
from exact import zoh_np


def ipm(H, g, G, h, iters=200):
    """min 1/2 u'Hu + g'u s.t. G u <= h: primal-dual interior point (dense, float64)."""
    nu, nc = H.shape[0], G.shape[0]
    u, s, lam = np.zeros(nu), np.maximum(h - G @ np.zeros(nu), 1.0), np.ones(nc)
    for _ in range(iters):
        rd, rp = H @ u + g + G.T @ lam, G @ u + s - h
        mu = s @ lam / nc
        if max(np.abs(rd).max(), np.abs(rp).max()) < 1e-13 and mu < 1e-14:
            break
        if mu < 1e-20:  # converged as far as rounding allows: further steps only drive s and
            break       # lambda to underflow (0/0 in lam/s: a NaN, "singular matrix")
        rhs_c = -s * lam + 0.1 * mu
        Mk = H + G.T @ (G * (lam / s)[:, None])
        try:
            du = np.linalg.solve(Mk, -rd - G.T @ ((rhs_c + lam * rp) / s))
        except np.linalg.LinAlgError:
            # nearly parallel active rows (a terminal row on a final limit row) drive lam/s to
            # 1e20 near the optimum; the Newton matrix is then singular in float64: stop there
            if mu < 1e-10 and max(np.abs(rd).max(), np.abs(rp).max()) < 1e-8:
                break
            raise
        ds = -rp - G @ du
        dl = (rhs_c - lam * ds) / s
        a = 1.0
        for v, dv in ((s, ds), (lam, dl)):
            neg = dv < 0
            if neg.any():
                a = min(a, 0.99 * np.min(-v[neg] / dv[neg]))
        u, s, lam = u + a * du, s + a * ds, lam + a * dl
    return u


def qp_matrices(system, W, r, x0, dt, limits, terminal=None):
    """The dense QP of one path: ``J(u) = 1/2 u'Hu + g'u + const`` over ``u (N m,)``, the rows
    ``lo <= Ac u + c0 <= hi`` (stage rows of step k at ``k c .. (k+1) c``, then the rows with
    Cu = 0 at k = N, then the terminal rows) and the maps ``x_k = xf[k] + Gm[k] u``.

    Scalar weights (all these tests use). The bounds may be per step, ``(N or N+1, c)`` (the
    rows with Cu = 0 at k = N take the last). Returns a namespace of those arrays and ``w
    (N+1,)`` the weight of each step's output error (``dt Q``, at N ``S``)."""
    A, B, D = (np.asarray(a) for a in system)
    p, m = D.shape[0], B.shape[1]
    Q, P = float(W.Q) * np.eye(p), float(W.P) * np.eye(m)
    S = (0.0 if W.S is None else float(W.S)) * np.eye(p)
    Ad, Bd = zoh_np(A, B, dt)
    n, m = B.shape
    N = r.shape[0] - 1
    Phi = np.stack([np.linalg.matrix_power(Ad, k) for k in range(N + 1)])  # (N+1, n, n)
    Gm = np.zeros((N + 1, n, N * m))
    for k in range(1, N + 1):
        Gm[k] = Ad @ Gm[k - 1]
        Gm[k][:, (k - 1) * m:k * m] += Bd
    xf = Phi @ x0
    H, g = dt * np.kron(np.eye(N), P), np.zeros(N * m)
    for k in range(N + 1):
        w = dt * Q if k < N else S
        Gy = D @ Gm[k]
        H += Gy.T @ w @ Gy
        g += Gy.T @ w @ (D @ xf[k] - r[k])
    Cx, Cu, lo, hi = (np.asarray(a) for a in limits)
    rows, off, los, his = [], [], [], []
    for k in range(N):
        Uk = np.zeros((m, N * m))
        Uk[:, k * m:(k + 1) * m] = np.eye(m)
        rows.append(Cx @ Gm[k] + Cu @ Uk)
        off.append(Cx @ xf[k])
        los.append(lo if lo.ndim == 1 else lo[k])
        his.append(hi if hi.ndim == 1 else hi[k])
    state = ~np.any(Cu != 0, axis=1)
    rows.append(Cx[state] @ Gm[N])
    off.append(Cx[state] @ xf[N])
    los.append((lo if lo.ndim == 1 else lo[-1])[state])
    his.append((hi if hi.ndim == 1 else hi[-1])[state])
    if terminal is not None:
        Ct, tgt, tlo, thi = (np.asarray(a) for a in terminal)
        rows.append(Ct @ Gm[N])
        off.append(Ct @ xf[N] - tgt)
        los.append(tlo)
        his.append(thi)
    Ac, c0, lo_, hi_ = (np.concatenate(a) for a in (rows, off, los, his))
    w = np.append(np.full(N, dt * float(W.Q)), 0.0 if W.S is None else float(W.S))
    return SimpleNamespace(H=H, g=g, Ac=Ac, c0=c0, lo=lo_, hi=hi_, xf=xf, Gm=Gm, D=D, r=r,
                           w=w, Pd=dt * P, m=m)


def solve_qp(qp):
    """``(x (N+1, n), u (N, m))``, the optimum of :func:`qp_matrices`' QP by :func:`ipm`."""
    up, dn = np.isfinite(qp.hi), np.isfinite(qp.lo)
    Gc = np.concatenate([qp.Ac[up], -qp.Ac[dn]])
    hc = np.concatenate([qp.hi[up] - qp.c0[up], qp.c0[dn] - qp.lo[dn]])
    u = ipm(qp.H, qp.g, Gc, hc)
    x = qp.xf + np.einsum("kij,j->ki", qp.Gm, u)
    return x, u.reshape(-1, qp.m)


def dense_qp(system, W, r, x0, dt, limits, terminal=None):
    """The constrained problem's optimum ``(x (N+1, n), u (N, m))`` from the dense QP in u
    (:func:`qp_matrices`, :func:`ipm`)."""
    return solve_qp(qp_matrices(system, W, r, x0, dt, limits, terminal))


def cost_gradient(qp, x, u):
    """``(dJ/du (N m,), its input part dt P u)`` at the controls ``u (N, m)`` with the output
    errors taken from the states ``x (N+1, n)`` given (e.g. a solver's own trajectory, so that
    its rounding of x does not count as a gradient error)."""
    e = qp.w[:, None] * (x @ qp.D.T - qp.r)  # (N+1, p) weighted output errors
    Pu = (u @ qp.Pd.T).ravel()
    return np.einsum("kij,ki->j", qp.Gm, e @ qp.D) + Pu, Pu


def tracking_cost(system, W, r, x0, dt, u):
    """``J = 1/2 e_N' S e_N + dt/2 sum_k (e_k' Q e_k + u_k' P u_k)`` of controls ``u (N, m)``
    by simulating the exact ZOH dynamics from ``x0`` (scalar weights)."""
    A, B, D = (np.asarray(a, float) for a in system)
    Ad, Bd = zoh_np(A, B, dt)
    x, J = np.asarray(x0, float), 0.0
    for k in range(u.shape[0]):
        e = r[k] - D @ x
        J += dt / 2 * (float(W.Q) * e @ e + float(W.P) * u[k] @ u[k])
        x = Ad @ x + Bd @ u[k]
    e = r[u.shape[0]] - D @ x
    return J + 0.5 * (0.0 if W.S is None else float(W.S)) * e @ e
