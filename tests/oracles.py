"""Independent NumPy/SciPy oracles for the fuzz suite (never imports lqtjax).

Intended semantics (paper §3, eqs. (10)-(19)); e = r - D x,
J = 1/2 e(t_f)' S e(t_f) + 1/2 int_0^{t_f} (e'Qe + u'Pu) dt.

* ``discrete_kkt``: the exact zero-order-hold problem, x_{k+1} = Ad x_k + Bd u_k,
  J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k'Qe_k + u_k'Pu_k), solved as one sparse KKT system in
  (u_0, x_1, ..., u_{N-1}, x_N) (equilibrated LU + iterative refinement).
* ``discrete_dp``: the same problem by the backward dynamic-programming recursion; with
  ``horizon="infinite"`` the constant DARE gain and the adjoint's steady-state terminal value
  (``terminal="steady"``) or h_N = 0 (``terminal="zero"``, what the solver did before the fix).
* ``continuous_ivp``: r piecewise linear between samples; R (15)-(16) and h (17)-(18) backward,
  then x (19) and the running cost forward, all by ``scipy.integrate.solve_ivp`` (Radau: stiff
  terminal transients and the kinks of r at t_k defeat DOP853's error estimate, ~1e-7).
  ``horizon="infinite"``: CARE gain, steady-state (or zero) terminal adjoint.
* ``continuous_bvp``: the same continuous problem as the linear two-point boundary-value problem
  of the Hamiltonian system z = (x, lambda), lambda = R x + h, solved exactly on the grid for
  piecewise-linear r (first-order-hold transition of each interval, one sparse solve). Exact up
  to the conditioning of exp(H dt) (fine for rho*dt <~ 5); used to validate ``continuous_ivp``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
from exact import foh_maps, zoh_np


class OracleError(RuntimeError):
    """The oracle itself cannot solve this draw (ARE failed, integrator failed, ill-posed)."""


@dataclass
class Result:
    x: np.ndarray  # (N+1, n)
    u: np.ndarray  # (N+1, m) continuous; (N, m) discrete (u_0..u_{N-1})
    cost: float
    h: np.ndarray | None = None


def zoh(A, B, dt):
    """Ad, Bd by expm of [[A, B], [0, 0]] dt (one copy: tests/exact.py)."""
    return zoh_np(A, B, dt)


def steady_adjoint(A, B, D, Q, P, dt, r_held):
    """``h = -(I - Acl')^-1 dt D'Q r`` of the reference held at ``r_held (p,)``: ``(n,)``.

    ``I - Acl = -((Ad - I) + Bd G)`` with ``Ad - I = A int_0^dt exp(A s) ds`` read off SciPy's
    expm of ``[[A, I], [0, 0]] dt``: the naive ``I - (Ad + Bd G)`` cancels when dt is small
    against the closed loop (the fuzz draw with rho(Acl) = 1 - 4e-5 lost 5e-9 there)."""
    n = A.shape[0]
    _, G, _, _ = dare_gain(A, B, D, Q, P, dt)
    _, Bd = zoh(A, B, dt)
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n], block[:n, n:] = A, np.eye(n)
    AdmI = A @ scipy.linalg.expm(block * dt)[:n, n:]
    return np.linalg.solve(-(AdmI + Bd @ G).T, -dt * D.T @ Q @ r_held)


def foh(A, B, dt):
    """Exact step of z' = A z + B w for w linear on [0, dt]: z1 = Ad z0 + G0 w0 + G1 w1."""
    return foh_maps(A, B, dt)


def hamiltonian(A, B, D, Q, P):
    BPB = B @ np.linalg.solve(P, B.T)
    return np.block([[A, -BPB], [-D.T @ Q @ D, -A.T]])


def spectral_radius(M) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def stiffness(A, B, D, Q, P, S):
    """rho (Hamiltonian spectral radius) and rho_f (closed loop at t_f, A - B P^-1 B' D'SD)."""
    BPB = B @ np.linalg.solve(P, B.T)
    return (spectral_radius(hamiltonian(A, B, D, Q, P)),
            spectral_radius(A - BPB @ D.T @ S @ D))


def discrete_cost(D, Q, P, S, r, x, u, dt) -> float:
    e = r - x @ D.T
    run = np.einsum("ki,ij,kj->", e[:-1], Q, e[:-1]) + np.einsum("ki,ij,kj->", u, P, u)
    return float(0.5 * e[-1] @ S @ e[-1] + 0.5 * dt * run)


def _solve_refined(K, rhs, iters=3):
    """Ruiz-equilibrated sparse LU of K with a few steps of iterative refinement."""
    K = K.tocsc()
    dr = np.ones(K.shape[0])
    Ks = K
    for _ in range(8):
        s = np.sqrt(np.maximum(abs(Ks).max(axis=1).toarray().ravel(), 1e-300))
        dr /= s
        Ks = scipy.sparse.diags(dr) @ K @ scipy.sparse.diags(dr)
    try:
        lu = scipy.sparse.linalg.splu(Ks.tocsc())
    except RuntimeError as err:  # "Factor is exactly singular" (a long-profile draw)
        raise OracleError(f"sparse KKT factorisation failed: {err}") from err
    sol = dr[:, None] * lu.solve(dr[:, None] * rhs)
    for _ in range(iters):
        res = rhs - K @ sol
        sol = sol + dr[:, None] * lu.solve(dr[:, None] * res)
    return sol


def discrete_kkt(A, B, D, Q, P, S, r, x0, dt, *, terminal=None) -> Result:
    """Finite-horizon ZOH problem as a sparse KKT solve; r (N+1, p) or (batch, N+1, p).

    ``terminal = (X, h_N)`` replaces the terminal cost ``1/2 e_N' S e_N`` by the state-space
    ``1/2 x_N' X x_N + h_N' x_N`` (h_N: ``(n,)``, unbatched r only); the reported cost still
    uses S (as ``lqt.solve`` does for every horizon)."""
    r = np.asarray(r, float)
    batched = r.ndim == 3
    rb = r if batched else r[None]
    x0b = np.broadcast_to(np.asarray(x0, float), (rb.shape[0], A.shape[0]))
    n, m = B.shape
    N = rb.shape[1] - 1
    Ad, Bd = zoh(A, B, dt)
    nz = N * (n + m)  # z = (u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N)
    Qx, Sx = dt * D.T @ Q @ D, D.T @ S @ D
    if terminal is not None:
        Sx = np.asarray(terminal[0], float)
    blocks = []
    for k in range(N):
        blocks += [dt * P, Sx if k == N - 1 else Qx]
    H = scipy.sparse.block_diag(blocks, format="csr")
    rows, cols, vals = [], [], []

    def put(r0, c0, M):
        i, j = np.nonzero(np.ones_like(M, bool))
        rows.extend(r0 + i)
        cols.extend(c0 + j)
        vals.extend(M[i, j])

    for k in range(N):  # x_{k+1} - Ad x_k - Bd u_k = [Ad x0 if k == 0]
        ru, rx = k * (n + m), k * (n + m) + m
        put(k * n, rx, np.eye(n))
        put(k * n, ru, -Bd)
        if k > 0:
            put(k * n, rx - (n + m), -Ad)
    C = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(N * n, nz))
    K = scipy.sparse.bmat([[H, C.T], [C, None]], format="csc")
    rhs = np.zeros((nz + N * n, rb.shape[0]))
    for b in range(rb.shape[0]):
        for k in range(1, N + 1):
            if k < N:
                w = dt * D.T @ Q @ rb[b, k]
            else:
                w = D.T @ S @ rb[b, N] if terminal is None else -np.asarray(terminal[1], float)
            rhs[(k - 1) * (n + m) + m:k * (n + m), b] = w
        rhs[nz:nz + n, b] = Ad @ x0b[b]
    sol = _solve_refined(K, rhs)
    out = []
    for b in range(rb.shape[0]):
        z = sol[:nz, b].reshape(N, n + m)
        u = z[:, :m]
        x = np.vstack([x0b[b], z[:, m:]])
        out.append(Result(x, u, discrete_cost(D, Q, P, S, rb[b], x, u, dt)))
    return out if batched else out[0]


def _dare_residual(Ad, Bd, Qd, Pd, X):
    BX = Bd.T @ X
    R = Ad.T @ X @ Ad - X - (BX @ Ad).T @ np.linalg.solve(Pd + BX @ Bd, BX @ Ad) + Qd
    return np.abs(R).max() / max(np.abs(X).max(), 1e-300)


def _hewer_refine(Ad, Bd, Qd, Pd, X, steps=3):
    """Newton-Hewer steps from SciPy's X (kept only while they lower the DARE residual).

    SciPy's Schur-based DARE loses digits where the closed loop has a pole near 1 (a slow plant
    sampled fast): a long-profile draw had a relative residual of 1.4e-10 and X 2.6e-6 off, which
    the constant-gain DP oracle then amplified by 1 / (1 - rho(Acl)) = 1e4. Each step solves
    the Stein equation ``X = Acl' X Acl + Qd + G' Pd G`` of the current gain (quadratic
    convergence from a stabilising X)."""
    best = _dare_residual(Ad, Bd, Qd, Pd, X)
    for _ in range(steps):
        if not np.all(np.isfinite(X)):
            break
        G = -np.linalg.solve(Pd + Bd.T @ X @ Bd, Bd.T @ X @ Ad)
        Acl = Ad + Bd @ G
        if spectral_radius(Acl) >= 1:
            break
        Xn = scipy.linalg.solve_discrete_lyapunov(Acl.T, Qd + G.T @ Pd @ G)
        Xn = 0.5 * (Xn + Xn.T)
        res = _dare_residual(Ad, Bd, Qd, Pd, Xn) if np.all(np.isfinite(Xn)) else np.inf
        if not res < best:
            break
        X, best = Xn, res
    return X


def dare_gain(A, B, D, Q, P, dt):
    """Stabilising DARE of the ZOH problem: X, G, F (u = G x + F h_{k+1}), Acl."""
    Ad, Bd = zoh(A, B, dt)
    try:
        X = scipy.linalg.solve_discrete_are(Ad, Bd, dt * D.T @ Q @ D, dt * P)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise OracleError(f"DARE failed: {err}") from err
    X = _hewer_refine(Ad, Bd, dt * D.T @ Q @ D, dt * P, X)
    W = dt * P + Bd.T @ X @ Bd
    G = -np.linalg.solve(W, Bd.T @ X @ Ad)
    F = -np.linalg.solve(W, Bd.T)
    Acl = Ad + Bd @ G
    if not np.all(np.isfinite(X)) or spectral_radius(Acl) >= 1 - 1e-9:
        raise OracleError("DARE solution not stabilising")
    return X, G, F, Acl


def discrete_dp(A, B, D, Q, P, S, r, x0, dt, *, horizon="finite", terminal="steady") -> Result:
    """Backward DP recursion of the ZOH problem (finite or constant-gain infinite horizon)."""
    r = np.asarray(r, float)
    n, m = B.shape
    N = r.shape[0] - 1
    Ad, Bd = zoh(A, B, dt)
    Qx, DQ = dt * D.T @ Q @ D, dt * D.T @ Q
    h = np.zeros((N + 1, n))
    Gs, Fs = np.zeros((N, m, n)), np.zeros((N, m, n))
    if horizon == "infinite":
        _, G, F, Acl = dare_gain(A, B, D, Q, P, dt)
        if terminal == "steady":
            h[N] = steady_adjoint(A, B, D, Q, P, dt, r[N])
        for k in range(N - 1, -1, -1):
            Gs[k], Fs[k] = G, F
            h[k] = Acl.T @ h[k + 1] - DQ @ r[k]
    else:
        R = D.T @ S @ D
        h[N] = -D.T @ S @ r[N]
        for k in range(N - 1, -1, -1):
            W = dt * P + Bd.T @ R @ Bd
            Gs[k] = -np.linalg.solve(W, Bd.T @ R @ Ad)
            Fs[k] = -np.linalg.solve(W, Bd.T)
            Acl = Ad + Bd @ Gs[k]
            h[k] = Acl.T @ h[k + 1] - DQ @ r[k]
            R = Qx + Ad.T @ R @ Acl
            R = 0.5 * (R + R.T)
    x = np.zeros((N + 1, n))
    u = np.zeros((N, m))
    x[0] = x0
    for k in range(N):
        u[k] = Gs[k] @ x[k] + Fs[k] @ h[k + 1]
        x[k + 1] = Ad @ x[k] + Bd @ u[k]
    return Result(x, u, discrete_cost(D, Q, P, S, r, x, u, dt), h)


def care_gain(A, B, D, Q, P):
    try:
        X = scipy.linalg.solve_continuous_are(A, B, D.T @ Q @ D, P)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise OracleError(f"CARE failed: {err}") from err
    G = -np.linalg.solve(P, B.T @ X)
    if not np.all(np.isfinite(X)) or np.max(np.linalg.eigvals(A + B @ G).real) >= 0:
        raise OracleError("CARE solution not stabilising")
    return X, G


def _interp(r, dt):
    N = r.shape[0] - 1

    def rf(t):
        k = min(max(int(t // dt), 0), N - 1)
        s = t / dt - k
        return r[k] + s * (r[k + 1] - r[k])

    return rf


def continuous_ivp(A, B, D, Q, P, S, r, x0, dt, *, horizon="finite", terminal="steady",
                   rtol=1e-11, method=None) -> Result:
    """Continuous-time optimum for piecewise-linear r, by solve_ivp, evaluated on the grid."""
    r = np.asarray(r, float)
    n = B.shape[0]
    N = r.shape[0] - 1
    tf = N * dt
    t = dt * np.arange(N + 1)
    Pinv = np.linalg.inv(P)
    BPB = B @ Pinv @ B.T
    Qx, DQ = D.T @ Q @ D, D.T @ Q
    rf = _interp(r, dt)
    if method is None:  # Radau: robust to stiff terminal transients and to r's kinks at t_k
        method = "Radau"
    if horizon == "infinite":
        X, G = care_gain(A, B, D, Q, P)
        Acl = A + B @ G
        hN = np.linalg.solve(Acl.T, DQ @ r[-1]) if terminal == "steady" else np.zeros(n)

        def back(tau, y):  # y = h; dh/dtau = (A+BG)' h - D'Q r
            return Acl.T @ y - DQ @ rf(tf - tau)

        def jac_b(tau, y):
            return Acl.T

        y0 = hN
    else:
        y0 = np.concatenate([(D.T @ S @ D).ravel(), -D.T @ S @ r[-1]])

        def back(tau, y):
            R = y[:n * n].reshape(n, n)
            h = y[n * n:]
            dR = R @ A + A.T @ R - R @ BPB @ R + Qx
            dh = (A.T - R @ BPB) @ h - DQ @ rf(tf - tau)
            return np.concatenate([(0.5 * (dR + dR.T)).ravel(), dh])

        jac_b = None
    scale_b = max(np.max(np.abs(y0)), 1.0)
    kw = {"jac": jac_b} if (jac_b is not None and method != "DOP853") else {}
    sb = scipy.integrate.solve_ivp(back, (0.0, tf), y0, method=method, rtol=rtol,
                                   atol=1e-14 * scale_b, dense_output=True, t_eval=tf - t[::-1],
                                   **kw)
    if not sb.success or not np.all(np.isfinite(sb.y)):
        raise OracleError(f"backward solve_ivp failed: {sb.message}")

    def Rh(tt):
        y = sb.sol(tf - tt)
        if horizon == "infinite":
            return X, y
        return y[:n * n].reshape(n, n), y[n * n:]

    def fwd(tt, z):
        R, h = Rh(tt)
        x = z[:n]
        u = -Pinv @ B.T @ (R @ x + h)
        e = rf(tt) - D @ x
        return np.concatenate([A @ x + B @ u, [0.5 * (e @ Q @ e + u @ P @ u)]])

    z0 = np.concatenate([np.asarray(x0, float), [0.0]])
    sf = scipy.integrate.solve_ivp(fwd, (0.0, tf), z0, method=method, rtol=rtol,
                                   atol=1e-14 * max(np.max(np.abs(x0)), 1.0), t_eval=t)
    if not sf.success or not np.all(np.isfinite(sf.y)):
        raise OracleError(f"forward solve_ivp failed: {sf.message}")
    x = sf.y[:n].T
    yb = sb.y[:, ::-1].T  # grid order
    if horizon == "infinite":
        hs = yb
        u = -(x @ X + hs) @ B @ Pinv.T
    else:
        Rs = yb[:, :n * n].reshape(-1, n, n)
        hs = yb[:, n * n:]
        u = -(np.einsum("kij,kj->ki", Rs, x) + hs) @ B @ Pinv.T
    eN = r[-1] - D @ x[-1]
    cost = float(sf.y[n, -1] + 0.5 * eN @ S @ eN)
    return Result(x, u, cost, hs)


def continuous_bvp(A, B, D, Q, P, S, r, x0, dt, *, horizon="finite", terminal="steady") -> Result:
    """Exact grid values of the continuous optimum (piecewise-linear r) via the Hamiltonian BVP.

    z = (x, lambda), z' = H z + [0; D'Q] r(t); x(0) = x0; finite: lambda_N = D'S (D x_N - r_N);
    infinite: lambda_N = X x_N + h_N (X the CARE solution, h_N its steady-state adjoint).
    The running cost is integrated exactly per interval by Van Loan's block exponential.
    """
    r = np.asarray(r, float)
    n, p = B.shape[0], D.shape[0]
    N = r.shape[0] - 1
    Hm = hamiltonian(A, B, D, Q, P)
    E = np.vstack([np.zeros((n, p)), D.T @ Q])
    Phi, G0, G1 = foh(Hm, E, dt)
    nn = 2 * n
    rows, cols, vals = [], [], []

    def put(r0, c0, M):
        i, j = np.nonzero(np.ones_like(M, bool))
        rows.extend(r0 + i)
        cols.extend(c0 + j)
        vals.extend(M[i, j])

    rhs = np.zeros(nn * (N + 1))
    put(0, 0, np.eye(n))
    rhs[:n] = x0
    for k in range(N):  # z_{k+1} - Phi z_k = G0 r_k + G1 r_{k+1}
        row = n + k * nn
        put(row, (k + 1) * nn, np.eye(nn))
        put(row, k * nn, -Phi)
        rhs[row:row + nn] = G0 @ r[k] + G1 @ r[k + 1]
    row = n + N * nn
    if horizon == "infinite":
        X, G = care_gain(A, B, D, Q, P)
        Acl = A + B @ G
        hN = np.linalg.solve(Acl.T, D.T @ Q @ r[-1]) if terminal == "steady" else np.zeros(n)
        put(row, N * nn, -X)
        rhs[row:] = hN
    else:
        put(row, N * nn, -D.T @ S @ D)
        rhs[row:] = -D.T @ S @ r[-1]
    put(row, N * nn + n, np.eye(n))
    K = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(nn * (N + 1),) * 2)
    z = _solve_refined(K, rhs[:, None])[:, 0].reshape(N + 1, nn)
    x, lam = z[:, :n], z[:, n:]
    u = -lam @ B @ np.linalg.inv(P).T
    # exact running cost (Van Loan): xi = (x, lambda, r, r') obeys xi' = M xi on each interval
    BPB = B @ np.linalg.solve(P, B.T)
    nx = nn + 2 * p
    M = np.zeros((nx, nx))
    M[:nn, :nn], M[:nn, nn:nn + p], M[nn:nn + p, nn + p:] = Hm, E, np.eye(p)
    W = np.zeros((nx, nx))
    W[:n, :n], W[:n, nn:nn + p] = D.T @ Q @ D, -D.T @ Q
    W[nn:nn + p, :n], W[nn:nn + p, nn:nn + p] = -Q @ D, Q
    W[n:nn, n:nn] = BPB
    F = scipy.linalg.expm(np.block([[-M.T, W], [np.zeros((nx, nx)), M]]) * dt)
    Wint = F[nx:, nx:].T @ F[:nx, nx:]
    xi = np.hstack([x[:-1], lam[:-1], r[:-1], np.diff(r, axis=0) / dt])
    eN = r[-1] - D @ x[-1]
    cost = 0.5 * float(np.einsum("ki,ij,kj->", xi, Wint, xi)) + 0.5 * float(eN @ S @ eN)
    return Result(x, u, cost, lam - np.einsum("ij,kj->ki", X, x) if horizon == "infinite"
                  else None)


def rel_err(a, b, floor=1e-12) -> float:
    """max|a - b| / (max|b| + floor); inf if a is not finite."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if not np.all(np.isfinite(a)):
        return float("inf")
    return float(np.max(np.abs(a - b)) / (np.max(np.abs(b)) + floor))
