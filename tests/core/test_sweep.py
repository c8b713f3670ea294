"""The two-sweep per-reference half of a sequential solve (lqtjax.core.sweep, issue 20).

- against the stage-by-stage path (``lqtjax.core.sweep.staged``, the same equations pass by
  pass; what every other strategy runs): every field and the status, both methods, every
  horizon, output subsets, batch shapes, a prime N (chunks of one step) and N = 32 (two chunks
  of 16), float64 (1e-12) and float32 (1e-5);
- against an independent oracle: the discrete finite-horizon problem as a dense least-squares
  problem over the stacked controls (NumPy), x, u, y and the cost;
- the status bits of a non-finite reference, as the staged path sets them.

The gradients of the swept solve against finite differences are tests/core/test_solve_grad.py
(N = 50: five chunks of 10).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import lqtjax as lqt
from lqtjax.core import solve as S
from lqtjax.core import sweep
from lqtjax.core.strategies import Sequential

DT = 0.02
FIELDS = ("x", "u", "y", "h", "cost")


def draw(seed=0, n=3, m=2, p=2):
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    A = M - (np.max(np.linalg.eigvals(M).real) + 0.5) * np.eye(n)
    B, D = rng.standard_normal((n, m)), rng.standard_normal((p, n))

    def spd(k, scale):
        X = rng.standard_normal((k, k))
        return scale * (X @ X.T / k + 0.5 * np.eye(k))

    return lqt.LinearSystem(A, B, D), lqt.Weights(spd(p, 20.0), spd(m, 1.0), spd(p, 5.0))


def refs(batch_shape, n_steps, p=2, seed=1):
    rng = np.random.default_rng(seed)
    t = DT * np.arange(n_steps + 1)
    return (np.sin(t[:, None] * rng.uniform(0.5, 2.0, (*batch_shape, 1, p)))
            + 0.1 * np.cumsum(rng.standard_normal((*batch_shape, n_steps + 1, p)), axis=-2))


def rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def core_solve(plan, r, x0, outputs, swept):
    """``solve_core`` of ``plan`` traced afresh, by the sweeps or by the staged path."""
    old = Sequential.sweeps
    Sequential.sweeps = swept
    try:
        fn = jax.jit(functools.partial(S.solve_core, dt=plan.dt, method=plan.method,
                                       horizon=plan.horizon, strategy="sequential",
                                       outputs=outputs))
        return fn(plan.cores[0], jnp.asarray(r, plan.dtype), jnp.asarray(x0, plan.dtype))
    finally:
        Sequential.sweeps = old


def test_chunk_length():
    assert sweep.chunk_length(4000, 16) == 16
    assert sweep.chunk_length(50, 16) == 10
    assert sweep.chunk_length(17, 16) == 1
    assert sweep.chunk_length(3, 16) == 3
    assert sweep.chunk_length(1, 16) == 1
    for n in range(1, 60):
        t = sweep.chunk_length(n, 7)
        assert n % t == 0 and 1 <= t <= 7
        assert all(n % k for k in range(t + 1, 8))
    assert sweep.chunk_for(("u", "cost")) == 1
    assert sweep.chunk_for(("x", "u")) == sweep.CHUNK


CASES = [  # (method, horizon, N, batch shape, outputs, dtype)
    ("continuous", "finite", 32, (2, 3), lqt.core.solution.OUTPUTS, "float64"),
    ("discrete", "finite", 17, (3,), lqt.core.solution.OUTPUTS, "float64"),
    ("continuous", "infinite", 17, (2,), ("u", "cost"), "float64"),
    ("discrete", "infinite_paper", 32, (2,), ("x", "h"), "float64"),
    ("continuous", "finite", 32, (3,), lqt.core.solution.OUTPUTS, "float32"),
    ("discrete", "infinite", 32, (3,), ("y", "u", "cost"), "float32"),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(map(str, c[:3])) + "-" + c[5])
def test_sweeps_equal_staged_passes(case):
    method, horizon, n_steps, batch, outputs, dtype = case
    system, weights = draw()
    plan = lqt.prepare(system, weights, DT, n_steps, method=method, horizon=horizon,
                       strategy="sequential", dtype=dtype)
    r = refs(batch, n_steps)
    x0 = 0.3 * np.random.default_rng(2).standard_normal((*batch, 3))
    got = core_solve(plan, r, x0, outputs, True)
    want = core_solve(plan, r, x0, outputs, False)
    tol = 1e-12 if dtype == "float64" else 1e-5
    for f in lqt.core.solution.OUTPUTS:
        if f not in outputs:
            assert getattr(got, f) is None
            continue
        a, b = getattr(got, f), getattr(want, f)
        assert a.shape == b.shape and a.dtype == b.dtype, f
        assert rel(a, b) < tol, (f, rel(a, b))
    np.testing.assert_array_equal(got.status, want.status)
    assert not np.any(got.status)
    if case not in (CASES[0], CASES[5]):  # the wiring, once per dtype (each is a compile)
        return
    # the public entry runs the sweeps (strategy "auto" is sequential on a CPU)
    sol = lqt.solve_plan(plan, r, x0, outputs=outputs)
    for f in set(outputs) & set(FIELDS):
        np.testing.assert_array_equal(getattr(sol, f), getattr(got, f))
    if method == "continuous" and horizon == "finite" and dtype == "float64":
        same = plan.solve(r, x0, outputs=outputs)  # Plan.solve is solve_plan
        for f in set(outputs) & set(FIELDS):
            np.testing.assert_array_equal(getattr(same, f), getattr(sol, f))


def dense_discrete(system, weights, r, x0, n_steps):
    """Discrete finite-horizon LQT by least squares over u_0..u_{N-1} (NumPy)."""
    A, B, D = (np.asarray(a) for a in system)
    Q, P, S_ = (np.asarray(w) for w in weights)
    n, m = B.shape
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * DT)
    Ad, Bd = M[:n, :n], M[:n, n:]
    # x_k = Ad^k x0 + sum_j Ad^(k-1-j) Bd u_j
    Sx = np.zeros(((n_steps + 1) * n, n))
    Su = np.zeros(((n_steps + 1) * n, n_steps * m))
    Sx[:n] = np.eye(n)
    for k in range(1, n_steps + 1):
        Sx[k * n:(k + 1) * n] = Ad @ Sx[(k - 1) * n:k * n]
        Su[k * n:(k + 1) * n] = Ad @ Su[(k - 1) * n:k * n]
        Su[k * n:(k + 1) * n, (k - 1) * m:k * m] = Bd
    Dbig = np.kron(np.eye(n_steps + 1), D)
    Wq = scipy.linalg.block_diag(*([DT * Q] * n_steps + [S_]))
    Wp = np.kron(np.eye(n_steps), DT * P)
    E = Dbig @ Su  # e = r - D x = (r - Dbig Sx x0) - E u
    e0 = r.ravel() - Dbig @ Sx @ x0
    u = np.linalg.solve(E.T @ Wq @ E + Wp, E.T @ Wq @ e0)
    x = (Sx @ x0 + Su @ u).reshape(n_steps + 1, n)
    e = e0 - E @ u
    cost = 0.5 * (e @ Wq @ e + u @ Wp @ u)
    u = u.reshape(n_steps, m)
    return x, np.concatenate([u, u[-1:]]), x @ D.T, cost


@pytest.mark.parametrize("n_steps", [17, 32])
def test_sweeps_match_dense_discrete_oracle(n_steps):
    system, weights = draw(seed=3)
    r = refs((2,), n_steps, seed=4)
    x0 = np.array([[0.2, -0.1, 0.3], [0.0, 0.5, -0.2]])
    sol = lqt.solve(system, weights, r, DT, x0, method="discrete", strategy="sequential")
    for b in range(2):
        x, u, y, cost = dense_discrete(system, weights, r[b], x0[b], n_steps)
        assert rel(sol.x[b], x) < 1e-10
        assert rel(sol.u[b], u) < 1e-10
        assert rel(sol.y[b], y) < 1e-10
        assert abs(float(sol.cost[b]) - cost) / cost < 1e-10


def test_sweeps_status_of_nonfinite_reference():
    system, weights = draw()
    plan = lqt.prepare(system, weights, DT, 17, strategy="sequential")
    r = refs((3,), 17)
    r[1, 5, 0] = np.nan
    x0 = np.zeros((3, 3))
    got = core_solve(plan, r, x0, ("u", "cost"), True)
    want = core_solve(plan, r, x0, ("u", "cost"), False)
    np.testing.assert_array_equal(got.status, want.status)
    assert list(np.asarray(got.status)) == [0, lqt.core.solution.STATUS_REFERENCE_NONFINITE, 0]
