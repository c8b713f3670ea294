"""Batches, vmap and jit: a batched solve equals a Python loop of single solves.

All tests share one small problem (double integrator in the plane, dt = 0.01, N = 50) so that
the compilations are shared with tests/test_solve_grad.py.
"""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt

solve_module = importlib.import_module("lqtjax.core.solve")

DT, N = 0.01, 50
SYSTEM = lqt.systems.double_integrator(2)
W = lqt.Weights(jnp.array([400.0, 100.0]), jnp.array([1.0, 2.0]), jnp.array([30.0, 10.0]))
PER_REF = ("x", "u", "y", "h", "cost")


def references(shape, seed=0):
    rng = np.random.default_rng(seed)
    steps = rng.standard_normal((*shape, N + 1, 2)) * 0.05
    return np.cumsum(steps, axis=-2) + np.sin(np.linspace(0, 3, N + 1))[:, None]


def assert_same(a, b, rtol=1e-12):
    a, b = np.asarray(a), np.asarray(b)
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * max(1.0, np.abs(b).max()))


@pytest.mark.parametrize(("method", "x0_shape"), [("continuous", (4,)), ("discrete", (3, 4))])
def test_batch_equals_loop(method, x0_shape):
    """Batch (2, 3); x0 either one state for all, or (3, 4) broadcast over the leading 2."""
    r = references((2, 3))
    x0 = np.random.default_rng(1).standard_normal(x0_shape)
    sol = lqt.solve(SYSTEM, W, r, DT, x0, method=method)
    assert sol.x.shape == (2, 3, N + 1, 4) and sol.u.shape == (2, 3, N + 1, 2)
    assert sol.y.shape == (2, 3, N + 1, 2) and sol.h.shape == (2, 3, N + 1, 4)
    assert sol.cost.shape == (2, 3) and sol.t.shape == (N + 1,)
    assert sol.G.shape == (N + 1, 2, 4) and sol.R.shape == (N + 1, 4, 4)
    for i in range(2):
        for j in range(3):
            x0_ij = x0 if x0.ndim == 1 else x0[j]
            single = lqt.solve(SYSTEM, W, r[i, j], DT, x0_ij, method=method)
            for k in PER_REF:
                assert_same(getattr(sol, k)[i, j], getattr(single, k))
            assert_same(sol.G, single.G)
            assert_same(sol.R, single.R)


def test_empty_batch():
    sol = lqt.solve(SYSTEM, W, np.zeros((0, N + 1, 2)), DT)
    assert sol.x.shape == (0, N + 1, 4) and sol.cost.shape == (0,)


def test_vmap_over_weights_equals_loop():
    r = references(())
    x0 = np.array([0.0, 0.1, 0.0, 0.0])
    Qs = jnp.stack([jnp.array([[400.0, 50.0], [50.0, 100.0]]) * s for s in (0.5, 1.0, 2.0)])

    def run(Q):
        sol = lqt.solve(SYSTEM, lqt.Weights(Q, W.P, W.S), r, DT, x0)
        return sol.u, sol.x, sol.cost, sol.G

    batched = jax.vmap(run)(Qs)
    for b, Q in enumerate(Qs):
        for got, want in zip(batched, run(Q), strict=True):
            assert_same(got[b], want)


def test_jit_around_solve_traces_once():
    r = references(())
    traces = []

    @jax.jit
    def run(r, x0):
        traces.append(1)
        sol = lqt.solve(SYSTEM, W, r, DT, x0)
        return sol.u, sol.cost

    x0 = np.array([0.2, 0.0, 0.0, 0.0])
    u, J = run(r, x0)
    eager = lqt.solve(SYSTEM, W, r, DT, x0)
    assert_same(u, eager.u)
    assert_same(J, eager.cost)
    u2, _ = run(2.0 * r, 2.0 * x0)  # same shapes, new values: no retrace
    assert len(traces) == 1
    assert_same(u2, 2.0 * eager.u)  # the problem is linear in (r, x0)
    # documented: under a user's jit the value checks are skipped; a NaN shows in the cost
    _, J_nan = run(np.where(np.arange(N + 1)[:, None] == 7, np.nan, r), x0)
    assert not np.isfinite(float(J_nan))
    assert len(traces) == 1


def test_same_shapes_do_not_recompile():
    r = references(())
    lqt.solve(SYSTEM, W, r, DT).x.block_until_ready()
    size = solve_module._solve._cache_size()
    for scale in (0.5, 3.0):
        W2 = lqt.Weights(W.Q * scale, W.P, [1.0, 2.0])
        lqt.solve(SYSTEM, W2, r * scale, DT, np.full(4, scale)).x.block_until_ready()
    assert solve_module._solve._cache_size() == size
    # a scalar / vector / matrix weight is expanded before the compiled function
    lqt.solve(SYSTEM, lqt.Weights(5.0, np.eye(2), None), r, DT).x.block_until_ready()
    assert solve_module._solve._cache_size() == size
