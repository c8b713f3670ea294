"""Anderson acceleration (lqtjax.constrained.anderson) on linear fixed-point maps, against the
fixed point from a direct solve."""

import jax
import jax.numpy as jnp
import numpy as np

from lqtjax.constrained import anderson


def _run(M, b, steps, mem, accelerate=True):
    xi, m = jnp.zeros(b.shape[0]), anderson.empty(mem, b.shape[0], b.dtype)

    def body(c, _):
        xi, m = c
        f = M @ xi + b
        if not accelerate:
            return (f, m), None
        return anderson.step(m, xi, f), None

    (xi, _), _ = jax.lax.scan(body, (xi, m), None, length=steps)
    return xi


def test_accelerated_iteration_reaches_the_direct_fixed_point_faster():
    rng = np.random.default_rng(0)
    d = 40
    U, _ = np.linalg.qr(rng.standard_normal((d, d)))
    M = U @ np.diag(np.linspace(0.5, 0.98, d)) @ U.T  # contraction, slow (rate 0.98)
    b = rng.standard_normal(d)
    exact = np.linalg.solve(np.eye(d) - M, b)
    M, b = jnp.asarray(M), jnp.asarray(b)
    plain = np.abs(np.asarray(_run(M, b, 60, 10, accelerate=False)) - exact).max()
    fast = np.abs(np.asarray(_run(M, b, 60, 10)) - exact).max()
    assert fast < 1e-8 * np.abs(exact).max() < plain


def test_safeguard_drops_memory_when_the_residual_grows():
    m = anderson.empty(3, 2, jnp.float64)
    xi, m = anderson.step(m, jnp.zeros(2), jnp.ones(2))  # first point: plain step
    np.testing.assert_array_equal(xi, jnp.ones(2))
    m = m._replace(plain=jnp.asarray(False))  # as if xi had been an accelerated point
    xi, m = anderson.step(m, xi, xi + 10.0)  # residual grew 10x: point discarded, memory
    np.testing.assert_array_equal(xi, jnp.ones(2))  # dropped, the last point's plain successor
    np.testing.assert_array_equal(m.xi, jnp.zeros(2))
    assert int(m.pairs) == 0
    m = anderson.reset(m)
    assert bool(m.fresh) and int(m.pairs) == 0
