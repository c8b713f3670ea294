"""Checked mode under the caller's jit: ``Solution.status`` and ``lqt.check`` (issue 9, item 7).

Under ``jax.jit`` the solve cannot raise; the device-side checks computed in the same compiled
call must flag what the eager checks would have rejected, and ``lqt.check`` must raise on it.
"""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt

S = importlib.import_module("lqtjax.core.solve")

DI = lqt.systems.double_integrator(1)
R = jnp.ones((101, 1))
R3 = np.ones((3, 101, 1))
# one compile shared by the three tests of a batch of 3 references under the caller's jit
# (q traced, so a negative q is seen only by the device-side check)
solve_jit = jax.jit(lambda q, r: lqt.solve(DI, lqt.Weights(q, 1.0), r, 1e-2))


def test_negative_q_under_jit_is_flagged():
    sol = solve_jit(-1.0, R3)
    assert np.all(np.asarray(sol.status) & S.STATUS_WEIGHTS_INVALID)
    with pytest.raises(ValueError, match="weights are invalid"):
        lqt.check(sol)


def test_valid_problem_under_jit_has_zero_status():
    sol = solve_jit(1.0, R3)
    assert np.all(np.asarray(sol.status) == 0)
    assert lqt.check(sol) is sol


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_unstabilisable_infinite_horizon_under_jit_is_flagged(method):
    """Unstable A with B = 0: no stabilising ARE solution, the certificate must fail."""
    bad = lqt.LinearSystem(jnp.array([[1.0]]), jnp.array([[0.0]]), jnp.array([[1.0]]))
    sol = jax.jit(lambda r: lqt.solve(bad, lqt.Weights(1.0, 1.0), r, 1e-2, method=method,
                                      horizon="infinite"))(R)
    assert int(sol.status) & S.STATUS_ARE_UNCERTIFIED
    with pytest.raises(ValueError, match="certificate"):
        lqt.check(sol)


def test_nan_reference_flags_only_that_reference():
    r = R3.copy()
    r[1, 40, 0] = np.nan
    sol = solve_jit(1e2, r)
    status = np.asarray(sol.status)
    assert status[0] == 0 and status[2] == 0
    assert status[1] & S.STATUS_REFERENCE_NONFINITE
    with pytest.raises(ValueError, match="1 of 3 references"):
        lqt.check(sol)


def test_direct_call_raises_on_nan_reference():
    with pytest.raises(ValueError, match="reference contains NaN or inf"):
        lqt.solve(DI, lqt.Weights(1e2, 1.0), R.at[5, 0].set(jnp.inf), 1e-2)


def test_outputs_subset_leaves_others_none():
    sol = lqt.solve(DI, lqt.Weights(1e2, 1.0), R, 1e-2, outputs=("u",))
    assert sol.u is not None and sol.x is None and sol.cost is None and sol.G is None
    full = lqt.solve(DI, lqt.Weights(1e2, 1.0), R, 1e-2)
    np.testing.assert_allclose(sol.u, full.u, rtol=0, atol=0)
    with pytest.raises(ValueError, match="outputs"):
        lqt.solve(DI, lqt.Weights(1e2, 1.0), R, 1e-2, outputs=("velocity",))
