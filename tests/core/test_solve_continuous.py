"""method="continuous" against a high-accuracy SciPy integration of the paper's (15)-(19).

The reference: R (15)-(16), h (17)-(18) and the value-function offset w integrated jointly
backward by DOP853 (rtol 1e-12), piecewise between the reference's corners (which sit on samples,
so that the sampled, piecewise-linear reference is the true one); then x (19) and the running
cost of (12) forward with R and h from the dense output. Also the value-function identity
J = 1/2 x0'R0 x0 + h0'x0 + w0 with w' = 1/2 h'BP^-1B'h - 1/2 r'Qr, w(t_f) = 1/2 r_f'S r_f.

Then optimality: smooth perturbations of the solved control, simulated exactly (first-order hold,
matrix exponentials) with the cost by composite Simpson on a finer grid, never lower the cost.
"""

import itertools

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from exact import foh_maps

import lqtjax as lqt

DT = 1e-3
RTOL = 1e-12


def piecewise_linear(knot_times, knot_values):
    knot_times = np.asarray(knot_times, float)
    knot_values = np.asarray(knot_values, float)

    def r(t):
        t = np.asarray(t, float)
        return np.stack([np.interp(t, knot_times, knot_values[:, i])
                         for i in range(knot_values.shape[1])], axis=-1)

    return r


def as_matrix(w, k):
    """A scalar / diagonal / full weight as a (k, k) matrix."""
    w = np.asarray(w, float)
    return w * np.eye(k) if w.ndim == 0 else np.diag(w) if w.ndim == 1 else w


def integrate_piecewise(fun, breaks, y0, **kw):
    """solve_ivp over consecutive [breaks[i], breaks[i+1]] (either direction); dense output."""
    segs, y = [], np.asarray(y0, float)
    for a, b in itertools.pairwise(breaks):
        sol = scipy.integrate.solve_ivp(fun, (a, b), y, method="DOP853", dense_output=True, **kw)
        assert sol.success, sol.message
        segs.append((min(a, b), max(a, b), sol.sol))
        y = sol.y[:, -1]

    def dense(t):
        t = np.atleast_1d(np.asarray(t, float))
        out = np.empty((t.size, y.size))
        for lo, hi, f in segs:
            mask = (t >= lo - 1e-12) & (t <= hi + 1e-12)
            if mask.any():
                out[mask] = f(t[mask]).T
        return out

    return dense, y


def scipy_reference(system, Q, P, S, knots, values, x0, t_f):
    """The optimal tracking solution of (12) by SciPy; everything on the grid DT."""
    A, B, D = (np.asarray(a) for a in system)
    n, m, p = A.shape[0], B.shape[1], D.shape[0]
    Q, P, S = (as_matrix(w, k) for w, k in ((Q, p), (P, m), (S, p)))
    BPB = B @ np.linalg.solve(P, B.T)
    Qx, DQ = D.T @ Q @ D, D.T @ Q
    r = piecewise_linear(knots, values)
    breaks = sorted(set(np.concatenate([[0.0, t_f], [k for k in knots if 0 < k < t_f]])))

    def backward(t, y):
        R = y[:n * n].reshape(n, n)
        h = y[n * n:n * n + n]
        rt = r(t)
        dR = -R @ A - A.T @ R + R @ BPB @ R - Qx  # (15)
        G = -np.linalg.solve(P, B.T @ R)  # (14)
        dh = -(A + B @ G).T @ h + DQ @ rt  # (17)
        dw = 0.5 * h @ BPB @ h - 0.5 * rt @ Q @ rt
        return np.concatenate([dR.ravel(), dh, [dw]])

    rf = r(t_f)
    yf = np.concatenate([(D.T @ S @ D).ravel(), -D.T @ S @ rf, [0.5 * rf @ S @ rf]])  # (16), (18)
    back, y0 = integrate_piecewise(backward, breaks[::-1], yf, rtol=RTOL, atol=1e-12)

    def Rh(t):
        y = back(t)
        return y[:, :n * n].reshape(-1, n, n), y[:, n * n:n * n + n]

    def forward(t, z):
        x = z[:n]
        R, h = Rh(t)
        u = -np.linalg.solve(P, B.T @ (R[0] @ x + h[0]))  # (13)
        e = r(t) - D @ x
        return np.concatenate([A @ x + B @ u, [0.5 * (e @ Q @ e + u @ P @ u)]])  # (19), (12)

    fwd, zf = integrate_piecewise(forward, breaks, np.concatenate([x0, [0.0]]), rtol=RTOL,
                                  atol=1e-12)
    t = DT * np.arange(round(t_f / DT) + 1)
    R, h = Rh(t)
    x = fwd(t)[:, :n]
    u = -np.einsum("mn,kn->km", np.linalg.solve(P, B.T), np.einsum("kij,kj->ki", R, x) + h)
    eN = rf - D @ zf[:n]
    J = zf[n] + 0.5 * eN @ S @ eN
    R0, h0, w0 = y0[:n * n].reshape(n, n), y0[n * n:n * n + n], y0[-1]
    J_value = 0.5 * x0 @ R0 @ x0 + h0 @ x0 + w0
    return dict(t=t, R=R, h=h, x=x, u=u, J=J, J_value=J_value, r=r(t))


CASES = {
    # the paper's §5 setting: double integrator in the plane, q = 1e4, p = 1, s = 0, a path of
    # straight lines with sharp corners (corners on samples), starting at rest at the first point
    "double_integrator": dict(
        system=lqt.systems.double_integrator(2), Q=1e4, P=1.0, S=0.0,
        knots=[0.0, 0.3, 0.8, 1.2, 1.5, 2.0],
        values=[[0.0, 0.0], [0.3, 0.0], [0.3, 0.5], [-0.1, 0.7], [0.0, 0.2], [0.0, 0.2]],
        x0=[0.0, 0.0, 0.0, 0.0], t_f=1.6),
    # the §2 hydraulic joint (7)-(9) with a terminal weight and a nonzero initial state
    "hydraulic_servo": dict(
        system=lqt.systems.hydraulic_servo(30.0, 0.4, 1.0), Q=400.0, P=1.0, S=50.0,
        knots=[0.0, 0.25, 0.75, 1.0, 1.6],
        values=[[0.1], [0.2], [-0.3], [-0.3], [0.2]],
        x0=[0.05, -0.2, 1.0], t_f=1.2),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    c = CASES[request.param]
    ref = scipy_reference(c["system"], c["Q"], c["P"], c["S"], c["knots"], c["values"],
                          np.asarray(c["x0"], float), c["t_f"])
    sol = lqt.solve(c["system"], lqt.Weights(c["Q"], c["P"], c["S"]), ref["r"], DT,
                    np.asarray(c["x0"]))
    return dict(c, ref=ref, sol=sol, name=request.param)


def rel(a, b):
    return float(np.abs(np.asarray(a) - b).max() / np.abs(b).max())


def test_matches_scipy_integration(case):
    sol, ref = case["sol"], case["ref"]
    errs = {k: rel(getattr(sol, k), ref[k]) for k in ("u", "x", "h", "R")}
    assert errs["u"] < 1e-6, errs
    assert errs["x"] < 1e-6 and errs["h"] < 1e-6 and errs["R"] < 1e-6, errs
    np.testing.assert_allclose(sol.t, ref["t"], rtol=1e-14, atol=1e-15)


def test_cost_matches_scipy_and_value_function(case):
    sol, ref = case["sol"], case["ref"]
    # the two SciPy routes agree with each other ...
    np.testing.assert_allclose(ref["J_value"], ref["J"], rtol=1e-8)
    # ... and with the Simpson cost of the solver
    np.testing.assert_allclose(sol.cost, ref["J"], rtol=1e-6)
    np.testing.assert_allclose(sol.cost, ref["J_value"], rtol=1e-6)


# ------------------------------------------------------------------------------ optimality
def cost_of_control(system, Q, P, S, r_fun, x0, t, U, substeps=4):
    """J of (12) for the control interpolated linearly between samples U (..., N+1, m): x by
    the exact first-order hold on a grid dt/substeps, the integral by composite Simpson."""
    A, B, D = (np.asarray(a) for a in system)
    m, p = B.shape[1], D.shape[0]
    Q, P, S = (as_matrix(w, k) for w, k in ((Q, p), (P, m), (S, p)))
    tf = np.linspace(t[0], t[-1], (len(t) - 1) * substeps + 1)
    frac = (np.arange(substeps) / substeps)[:, None]  # linear between samples
    U0, U1 = U[..., :-1, None, :], U[..., 1:, None, :]
    Uf = np.concatenate([(U0 + (U1 - U0) * frac).reshape(*U.shape[:-2], -1, m), U[..., -1:, :]],
                        axis=-2)
    Ad, G0, G1 = foh_maps(A, B, tf[1] - tf[0])
    x = [np.broadcast_to(x0, (*Uf.shape[:-2], x0.size))]
    for k in range(len(tf) - 1):
        x.append(x[-1] @ Ad.T + Uf[..., k, :] @ G0.T + Uf[..., k + 1, :] @ G1.T)
    x = np.stack(x, -2)
    e = r_fun(tf) - x @ D.T
    L = 0.5 * (np.einsum("...ki,ij,...kj->...k", e, Q, e)
               + np.einsum("...ki,ij,...kj->...k", Uf, P, Uf))
    w = np.ones(len(tf))
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0  # Simpson over pairs of sub-steps
    J = (tf[1] - tf[0]) / 3.0 * (L @ w) + 0.5 * np.einsum("...i,ij,...j->...", e[..., -1, :], S,
                                                           e[..., -1, :])
    return J


def perturbation_study(name, eps_list=(1e-1, 3e-2, 1e-2), seed=3):
    """(J0, sol.cost, [(eps, J(u + eps d), J(u - eps d))]) for smooth directions d."""
    c = CASES[name]
    r_fun = piecewise_linear(c["knots"], c["values"])
    t = DT * np.arange(round(c["t_f"] / DT) + 1)
    x0 = np.asarray(c["x0"], float)
    sol = lqt.solve(c["system"], lqt.Weights(c["Q"], c["P"], c["S"]), r_fun(t), DT, x0)
    u = np.asarray(sol.u)
    args = (c["system"], c["Q"], c["P"], c["S"], r_fun, x0, t)
    J0 = cost_of_control(*args, u)
    rng = np.random.default_rng(seed)
    T, scale = t[-1], np.abs(u).max()
    bumps = []
    for _ in range(6):
        freq = rng.integers(1, 6, size=u.shape[1])
        phase = rng.uniform(0, 2 * np.pi, size=u.shape[1])
        bumps.append(np.sin(np.pi * freq * t[:, None] / T + phase)
                     * rng.standard_normal(u.shape[1]))
    t_corner = c["knots"][1]
    bumps.append(np.exp(-(((t - t_corner) / 0.05) ** 2))[:, None] * np.ones(u.shape[1]))
    d = np.stack(bumps) / np.abs(np.stack(bumps)).max(axis=(1, 2), keepdims=True)
    out = []
    for eps in eps_list:
        out.append((eps, cost_of_control(*args, u + eps * scale * d),
                    cost_of_control(*args, u - eps * scale * d)))
    return J0, float(sol.cost), out


@pytest.mark.parametrize("name", list(CASES))
def test_smooth_perturbations_never_lower_cost(name):
    J0, cost, results = perturbation_study(name)
    # the independent quadrature of the solver's own control is its cost
    np.testing.assert_allclose(J0, cost, rtol=1e-6)
    for eps, Jp, Jm in results:
        assert np.all(Jp > J0) and np.all(Jm > J0), (eps, Jp - J0, Jm - J0)
        # stationarity: the first-order change is small next to the second-order one
        curvature = Jp + Jm - 2 * J0
        assert np.all(np.abs(Jp - Jm) < 1e-2 * curvature), (eps, (Jp - Jm) / curvature)
