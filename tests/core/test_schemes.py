"""The continuous scheme against an independent ODE oracle, its accuracy vs rho*dt, and the
infinite horizons' terminal adjoint.

The oracle (numpy/scipy only, no lqtjax) integrates the paper's equations with
``scipy.integrate.solve_ivp`` for a reference that is a straight line between samples, one
sample interval at a time (so the kinks of r at the samples are never inside a step):

- backward from t_f: the Riccati equation (15) from R(t_f) = D'SD (16) together with the adjoint
  (17) from h(t_f) = -D'S r_N (18), keeping each interval's dense output;
- forward from x0: the state (19) under u = G x - P^-1 B' h (13)-(14), with R(t), h(t) from the
  backward dense output, and the running cost 1/2 (e'Qe + u'Pu) as an extra state.

Radau with rtol 1e-11, atol 1e-13 for the oracle cases; the rho*dt sweep uses DOP853 with rtol
1e-13 (one interval spans at most ~20 time constants of the fastest mode, not stiff enough to
matter, and Radau there is 10x slower); the two integrators are checked against each other on the
stiff case.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

import lqtjax as lqt
from lqtjax.core import schemes

RADAU = dict(method="Radau", rtol=1e-11, atol=1e-13)
DOP853 = dict(method="DOP853", rtol=1e-13, atol=1e-15)


def ivp_oracle(A, B, D, Q, P, S, r, x0, dt, *, method, rtol, atol):
    """x, u, h, R at the samples and the cost J (12), for one reference r (N+1, p)."""
    n, N = A.shape[0], r.shape[0] - 1
    PiBt = np.linalg.solve(P, B.T)
    BPB, DQD, DQ = B @ PiBt, D.T @ Q @ D, D.T @ Q
    kw = dict(method=method, rtol=rtol, atol=atol)

    def r_at(k, t):
        return r[k] + (t / dt - k) * (r[k + 1] - r[k])

    R, h, dense = np.empty((N + 1, n, n)), np.empty((N + 1, n)), [None] * N
    R[N], h[N] = D.T @ S @ D, -D.T @ S @ r[N]
    for k in reversed(range(N)):
        def back(t, y, k=k):
            Rt, ht = y[:n * n].reshape(n, n), y[n * n:]
            dR = -(A.T @ Rt + Rt @ A - Rt @ BPB @ Rt + DQD)  # (15)
            dh = -((A - BPB @ Rt).T @ ht - DQ @ r_at(k, t))  # (17)
            return np.concatenate([(0.5 * (dR + dR.T)).ravel(), dh])

        s = scipy.integrate.solve_ivp(back, ((k + 1) * dt, k * dt),
                                      np.concatenate([R[k + 1].ravel(), h[k + 1]]),
                                      dense_output=True, **kw)
        assert s.success, s.message
        R[k], h[k], dense[k] = s.y[:n * n, -1].reshape(n, n), s.y[n * n:, -1], s.sol
    x, J = np.empty((N + 1, n)), 0.0
    x[0] = x0
    for k in range(N):
        def fwd(t, z, k=k):
            y = dense[k](t)
            Rt, ht, xt = y[:n * n].reshape(n, n), y[n * n:], z[:n]
            u = -PiBt @ (Rt @ xt + ht)
            e = r_at(k, t) - D @ xt
            return np.concatenate([A @ xt + B @ u, [0.5 * (e @ Q @ e + u @ P @ u)]])  # (19)

        s = scipy.integrate.solve_ivp(fwd, (k * dt, (k + 1) * dt), np.append(x[k], J), **kw)
        assert s.success, s.message
        x[k + 1], J = s.y[:n, -1], s.y[n, -1]
    u = -(np.einsum("kij,kj->ki", R, x) + h) @ PiBt.T
    eN = r[N] - D @ x[N]
    return dict(x=x, u=u, h=h, R=R, cost=J + 0.5 * eN @ S @ eN)


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if not np.all(np.isfinite(a)):
        return float("inf")
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def rho(A, B, D, Q, P) -> float:
    H = np.block([[A, -B @ np.linalg.solve(P, B.T)], [-D.T @ Q @ D, -A.T]])
    return float(np.max(np.abs(np.linalg.eigvals(H))))


def solve(c, dt, dtype=jnp.float64, **kw):
    a = {k: jnp.asarray(v, dtype) for k, v in c.items()}
    return lqt.solve(lqt.LinearSystem(a["A"], a["B"], a["D"]), lqt.Weights(a["Q"], a["P"], a["S"]),
                     a["r"], dt, a["x0"], method="continuous", **kw)


# --- a fixed random coupled plant (n=3, m=2, p=2), 2 references, N = 16 -----------------------
# (N only sets the oracle's cost, one solve_ivp per interval; rho*dt is set by DT3)

N3, DT3 = 16, 0.05


@pytest.fixture(scope="module")
def plant3():
    rng = np.random.default_rng(7)
    n, m, p = 3, 2, 2
    M = rng.standard_normal((n, n))
    A = M - (np.max(np.linalg.eigvals(M).real) - 0.3) * np.eye(n)  # one mildly unstable mode
    B, D = rng.standard_normal((n, m)), rng.standard_normal((p, n))

    def spd(k, scale):
        X = rng.standard_normal((k, k))
        return scale * (X @ X.T / k + 0.3 * np.eye(k))

    Q, P, S = spd(p, 30.0), spd(m, 0.5), spd(p, 50.0)
    k = np.arange(N3 + 1)
    r = np.stack([np.stack([np.sin(0.2 * k + ph), np.cos(0.13 * k) - 0.5], -1) for ph in (0, 1)])
    r = r + 0.2 * rng.standard_normal(r.shape)  # rough: the kinks at the samples matter
    x0 = rng.standard_normal((2, n))
    return dict(A=A, B=B, D=D, Q=Q, P=P, S=S, r=r, x0=x0)


@pytest.fixture(scope="module")
def random_case(plant3):
    c = plant3
    sol = solve(c, DT3)
    assert np.all(np.asarray(sol.status) == 0)
    orc = [ivp_oracle(c["A"], c["B"], c["D"], c["Q"], c["P"], c["S"], c["r"][b], c["x0"][b], DT3,
                      **RADAU) for b in range(2)]
    return sol, orc


def test_random_plant_is_nontrivial(plant3):
    c = plant3
    assert np.max(np.linalg.eigvals(c["A"]).real) > 0  # open-loop unstable, coupled
    assert 0.2 < rho(c["A"], c["B"], c["D"], c["Q"], c["P"]) * DT3 < 2.0


def test_continuous_matches_ivp_oracle(plant3, random_case):
    sol, orc = random_case
    PiBt = np.linalg.solve(plant3["P"], plant3["B"].T)
    for b, o in enumerate(orc):
        for f in ("u", "x", "h"):
            assert rel(getattr(sol, f)[b], o[f]) <= 1e-8, (b, f, rel(getattr(sol, f)[b], o[f]))
        assert rel(sol.R, o["R"]) <= 1e-8, rel(sol.R, o["R"])
        # (13)-(14) from the solution's own fields: u = G x - P^-1 B' h
        u = np.einsum("kmn,kn->km", np.asarray(sol.G), np.asarray(sol.x[b])) - np.asarray(
            sol.h[b]) @ PiBt.T
        assert rel(u, o["u"]) <= 1e-8, rel(u, o["u"])


def test_continuous_cost_matches_ivp_oracle(random_case):
    sol, orc = random_case
    for b, o in enumerate(orc):
        assert abs(float(sol.cost[b]) - o["cost"]) <= 1e-8 * abs(o["cost"]), (b, sol.cost, o)


# --- the stiff terminal case of the issue -----------------------------------------------------

ISSUE = dict(A=np.array([[0.0, 1.0], [-0.0657, -0.0769]]), B=np.array([[1.6088], [1.6434]]),
             D=np.array([[1.0, 0.0]]), Q=np.array([[3734.0]]), P=np.array([[2.261]]),
             S=np.array([[891.8]]))
ISSUE_DT, ISSUE_N = 0.0017, 222


@pytest.fixture(scope="module")
def issue_case():
    c = dict(ISSUE, r=np.ones((ISSUE_N + 1, 1)), x0=np.array([1.0, 0.0]))
    args = [c[k] for k in ("A", "B", "D", "Q", "P", "S", "r", "x0")]
    return c, ivp_oracle(*args, ISSUE_DT, **RADAU), ivp_oracle(*args, ISSUE_DT, **DOP853)


def test_issue_case_is_stiff_at_the_end(issue_case):
    c, _, _ = issue_case
    BPB = c["B"] @ np.linalg.solve(c["P"], c["B"].T)
    rho_f = np.max(np.abs(np.linalg.eigvals(c["A"] - BPB @ c["D"].T @ c["S"] @ c["D"])))
    assert rho_f * ISSUE_DT > 1.5  # the terminal transient is faster than the sampling
    assert rho(*(c[k] for k in ("A", "B", "D", "Q", "P"))) * ISSUE_DT < 0.2


def test_oracle_integrators_agree(issue_case):
    _, radau, dop = issue_case
    for f in ("u", "x", "h", "R"):
        assert rel(radau[f], dop[f]) <= 1e-10, (f, rel(radau[f], dop[f]))
    assert abs(radau["cost"] - dop["cost"]) <= 1e-10 * dop["cost"]
    # the issue's numbers
    assert abs(radau["u"][-1, 0] - 0.0113) <= 0.0001
    assert abs(radau["cost"] - 2.4756e-5) <= 0.0001e-5


def test_issue_case_matches_ivp_oracle(issue_case):
    c, o, _ = issue_case
    sol = solve(c, ISSUE_DT)
    for f in ("u", "x", "h", "R"):
        assert rel(getattr(sol, f), o[f]) <= 1e-8, (f, rel(getattr(sol, f), o[f]))
    PiBt = np.linalg.solve(c["P"], c["B"].T)  # u = G x - P^-1 B' h from the solution's fields
    u = np.einsum("kmn,kn->km", np.asarray(sol.G), np.asarray(sol.x)) - np.asarray(sol.h) @ PiBt.T
    assert rel(u, o["u"]) <= 1e-8
    assert abs(float(sol.u[-1, 0]) - 0.0113) <= 0.0001
    assert abs(float(sol.cost) - o["cost"]) <= 1e-8 * o["cost"], (float(sol.cost), o["cost"])


# --- (b) accuracy vs rho*dt ------------------------------------------------------------------
#
# A time scaling A, B, Q, P -> k A, k B, k Q, k P (S, r samples, x0 kept) is the same plant
# sampled at dt/k: it multiplies H by k, so it sweeps rho*dt at a fixed dt (and one compile serves
# the whole sweep). The reference is the float64 oracle; beyond the admitted bound lqt.solve
# refuses, and the table's entries there come from the jitted core without the entry checks.

# from the cancellation regime to just past each admitted bound (float32 3.0, float64 6.0)
SWEEP = (1e-3, 0.1, 1.0, 3.0, 4.0, 6.0, 8.0)
LIMIT = {8: 1e-8, 4: 1e-3}  # max rel. u error admitted up to the bound, by itemsize


def scaled(c, s):
    k = s / (rho(c["A"], c["B"], c["D"], c["Q"], c["P"]) * DT3)
    return dict(c, A=k * c["A"], B=k * c["B"], Q=k * c["Q"], P=k * c["P"])


def unchecked_u(c, dt, dtype):
    """u from the jitted core of lqt.solve, bypassing its entry checks (for rho*dt > bound)."""
    from lqtjax.core.solve import OUTPUTS, _solve
    from lqtjax.core.weights import as_matrices

    a = {k: jnp.asarray(v, dtype) for k, v in c.items()}
    W = as_matrices(lqt.Weights(a["Q"], a["P"], a["S"]), a["D"].shape[0], a["B"].shape[1], dtype)
    # the arguments lqt.solve passes (its compilation is reused)
    sol = _solve(lqt.LinearSystem(a["A"], a["B"], a["D"]), W, a["r"], a["x0"], dt=dt,
                 method="continuous", horizon="finite", strategy="auto", outputs=OUTPUTS)
    return np.asarray(sol.u)


def test_accuracy_vs_rho_dt(plant3):
    bound = schemes.CONTINUOUS_RHO_DT_MAX
    rows = []
    for s in SWEEP:
        c = scaled(plant3, s)
        assert abs(rho(c["A"], c["B"], c["D"], c["Q"], c["P"]) * DT3 - s) <= 1e-9 * s
        o = ivp_oracle(c["A"], c["B"], c["D"], c["Q"], c["P"], c["S"], c["r"][0], c["x0"][0],
                       DT3, **DOP853)
        row = [s]
        for dtype in (jnp.float64, jnp.float32):
            size = np.dtype(dtype).itemsize
            if s <= bound[size]:
                sol = solve(c, DT3, dtype)
                assert sol.u.dtype == dtype
                u = np.asarray(sol.u)
            else:
                try:
                    u = unchecked_u(c, DT3, dtype)
                except Exception:  # the private core changed: the entry is informational only
                    u = np.full_like(np.asarray(c["r"]), np.nan)
            row.append(rel(u[0], o["u"]))
        rows.append(row)
    print("\ncontinuous scheme: max |u - u_oracle| / max |u_oracle| vs rho(H)*dt "
          f"(admitted: float64 <= {bound[8]}, float32 <= {bound[4]})")
    print("   rho*dt     float64     float32")
    for s, e64, e32 in rows:
        m64 = " " if s <= bound[8] else "*"
        m32 = " " if s <= bound[4] else "*"
        print(f"  {s:7.3g}  {e64:9.2e}{m64}  {e32:9.2e}{m32}")
    print("  (* beyond the admitted bound: lqt.solve raises ValueError there)")
    for s, e64, e32 in rows:
        if s <= bound[8]:
            assert e64 <= LIMIT[8], (s, e64)
        if s <= bound[4]:
            assert e32 <= LIMIT[4], (s, e32)
    # and just beyond the bound lqt.solve refuses, naming dt and the bound
    for dtype, size in ((jnp.float64, 8), (jnp.float32, 4)):
        with pytest.raises(ValueError, match="dt"):
            solve(scaled(plant3, 1.01 * bound[size]), DT3, dtype)


@pytest.mark.parametrize("dtype, size", [(jnp.float64, 8), (jnp.float32, 4)])
def test_rho_dt_bound_has_a_stated_tolerance(plant3, dtype, size):
    """At the bound, and a rounding above it, lqt.solve admits; past the slack it refuses."""
    bound, rtol = schemes.CONTINUOUS_RHO_DT_MAX[size], schemes.CONTINUOUS_RHO_DT_RTOL
    for s in (bound, bound * (1 + 1e-3 * rtol), bound * (1 + 0.5 * rtol)):
        assert np.isfinite(np.asarray(solve(scaled(plant3, s), DT3, dtype).u)).all()
    with pytest.raises(ValueError, match="too large for method='continuous'"):
        solve(scaled(plant3, bound * (1 + 2 * rtol)), DT3, dtype)


# --- (d) infinite horizons with a held reference ---------------------------------------------

HELD_N, HELD_DT, HELD_R = 400, 0.05, 0.7
HELD_Q, HELD_P, HELD_S = 100.0, 1.0, 10.0


@pytest.fixture(scope="module")
def held():
    """Double integrator, r held at 0.7; x0 at rest on r and at rest at 0. One compile."""
    system = lqt.systems.double_integrator(1)
    W = lqt.Weights(HELD_Q, HELD_P, HELD_S)
    r = np.full((2, HELD_N + 1, 1), HELD_R)
    x0 = np.array([[HELD_R, 0.0], [0.0, 0.0]])

    @jax.jit
    def run(r, x0):
        return {f"{m}/{h}": lqt.solve(system, W, r, HELD_DT, x0, method=m, horizon=h,
                                      outputs=("y", "u", "h"))  # what the tests read
                for m in ("continuous", "discrete") for h in ("infinite", "infinite_paper")}

    sols = run(jnp.asarray(r), jnp.asarray(x0))
    for key, s in sols.items():
        assert np.all(np.asarray(s.status) == 0), key
    return sols


def steady_adjoint(method):
    """Independent (scipy) steady state of the adjoint for r held, in the scheme's convention."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B, D = np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])
    Q, P, r = np.array([[HELD_Q]]), np.array([[HELD_P]]), np.array([HELD_R])
    if method == "continuous":  # 0 = -(A - B P^-1 B' X)' h + D'Q r
        X = scipy.linalg.solve_continuous_are(A, B, D.T @ Q @ D, P)
        Acl = A - B @ np.linalg.solve(P, B.T @ X)
        return np.linalg.solve(Acl.T, D.T @ Q @ r)
    # zero-order hold: h = Acl' h - dt D'Q r, Acl = Ad + Bd G of the DARE gain
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * HELD_DT)
    Ad, Bd = E[:2, :2], E[:2, 2:]
    X = scipy.linalg.solve_discrete_are(Ad, Bd, HELD_DT * D.T @ Q @ D, HELD_DT * P)
    G = -np.linalg.solve(HELD_DT * P + Bd.T @ X @ Bd, Bd.T @ X @ Ad)
    return np.linalg.solve(np.eye(2) - (Ad + Bd @ G).T, -HELD_DT * D.T @ Q @ r)


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_infinite_keeps_held_reference(held, method):
    sol = held[f"{method}/infinite"]
    y, u, h = (np.asarray(a) for a in (sol.y, sol.u, sol.h))
    # starting at rest on r: stays there, no control, the whole horizon (end included)
    assert np.max(np.abs(y[0] - HELD_R)) <= 1e-10 * HELD_R
    assert np.max(np.abs(u[0])) <= 1e-9
    # starting at 0: y(t_f) = r
    assert abs(y[1, -1, 0] - HELD_R) <= 1e-8 * HELD_R, y[1, -1]
    # the terminal adjoint is the steady state of (17) for r held
    for b in range(2):
        assert rel(h[b, -1], steady_adjoint(method)) <= 1e-10, (h[b, -1], steady_adjoint(method))


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_infinite_paper_releases_reference(held, method):
    sol = held[f"{method}/infinite_paper"]
    y, h = np.asarray(sol.y), np.asarray(sol.h)
    np.testing.assert_array_equal(h[:, -1], 0.0)  # (43): h(t_f) = 0
    # with h(t_f) = 0 the law regulates towards y = 0 near t_f: the held reference is released
    assert np.all(np.abs(y[:, -1, 0] - HELD_R) >= 0.05 * HELD_R), y[:, -1]
    # ... but only near the end: 15 s (~30 closed-loop time constants) before t_f it is "infinite"
    k = HELD_N // 4
    assert np.max(np.abs(y[0, :k, 0] - HELD_R)) <= 1e-12 * HELD_R
    assert rel(h[:, :k], np.asarray(held[f"{method}/infinite"].h)[:, :k]) <= 1e-12
