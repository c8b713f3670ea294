"""float32 inputs under a global x64 setting stay float32 and agree with float64 to ~1e-3.

The paper's §5 setting: double integrator in the plane, q = 1e4, p = 1, s = 0, the
lines-and-arc reference at unit speed, dt = 1 ms, N = 4000 (4 s: the whole reference and a hold).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt

DT, N = 1e-3, 4000


@pytest.fixture(scope="module", params=["continuous", "discrete"])
def pair(request):
    assert jax.config.jax_enable_x64
    method = request.param
    W = lqt.Weights(1e4, 1.0, 0.0)
    sys32 = lqt.systems.double_integrator(2, dtype=jnp.float32)
    r32 = lqt.references.lines_and_arcs(DT, N, dtype=jnp.float32)
    sys64 = lqt.systems.double_integrator(2, dtype=jnp.float64)
    r64 = lqt.references.lines_and_arcs(DT, N, dtype=jnp.float64)
    assert sys32.A.dtype == r32.dtype == jnp.float32
    sol32 = lqt.solve(sys32, W, r32, DT, method=method)
    sol64 = lqt.solve(sys64, W, r64, DT, method=method)
    return method, sol32, sol64


def test_output_dtype_is_float32(pair):
    _, sol32, sol64 = pair
    for name, a in sol32._asdict().items():
        assert a.dtype == (jnp.int32 if name == "status" else jnp.float32), name
    for name, a in sol64._asdict().items():
        assert a.dtype == (jnp.int32 if name == "status" else jnp.float64), name
    assert lqt.feedforward(sol32).dtype == jnp.float32


def test_float32_close_to_float64(pair):
    method, sol32, sol64 = pair
    for name in ("x", "u", "y", "h", "G", "R"):
        a, b = np.asarray(getattr(sol32, name), np.float64), np.asarray(getattr(sol64, name))
        err = np.abs(a - b).max() / np.abs(b).max()
        assert err < 1e-3, (method, name, err)
    np.testing.assert_allclose(float(sol32.cost), float(sol64.cost), rtol=1e-3)
    assert np.all(np.isfinite(np.asarray(sol32.u)))
