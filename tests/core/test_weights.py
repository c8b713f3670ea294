"""Weights: scalar / diagonal / full forms expand to the same matrices and the same solution."""

import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core.weights import as_matrices, weight_matrix

DT, N = 0.01, 50  # the grid of tests/test_solve_batch.py (shared compilations)


def test_weight_matrix_forms():
    np.testing.assert_array_equal(weight_matrix(2.0, 3, "Q", jnp.float64), 2.0 * np.eye(3))
    np.testing.assert_array_equal(weight_matrix([1.0, 2.0, 3.0], 3, "Q", jnp.float64),
                                  np.diag([1.0, 2.0, 3.0]))
    M = np.array([[2.0, 0.5], [0.5, 1.0]])
    np.testing.assert_array_equal(weight_matrix(M, 2, "Q", jnp.float64), M)
    np.testing.assert_array_equal(weight_matrix(None, 2, "S", jnp.float64), np.zeros((2, 2)))
    W = as_matrices(lqt.Weights(3.0, [1.0, 2.0]), 2, 2, jnp.float32)
    assert W.Q.dtype == W.P.dtype == W.S.dtype == jnp.float32
    assert W.Q.shape == W.P.shape == W.S.shape == (2, 2)


@pytest.mark.parametrize("bad", [np.ones(3), np.ones((2, 3)), np.ones((2, 2, 2))])
def test_weight_matrix_bad_shape_names_field(bad):
    with pytest.raises(ValueError, match=r"weights\.S"):
        weight_matrix(bad, 2, "S", jnp.float64)


def test_weights_must_be_weights():
    system = lqt.systems.double_integrator(1)
    with pytest.raises(TypeError, match="weights"):
        lqt.solve(system, (1.0, 1.0), np.zeros((N + 1, 1)), DT)


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_scalar_vector_matrix_weights_agree(method):
    system = lqt.systems.double_integrator(2)
    rng = np.random.default_rng(0)
    r = np.cumsum(rng.standard_normal((N + 1, 2)), axis=0) * 0.05
    forms = [
        lqt.Weights(50.0, 2.0, 3.0),
        lqt.Weights(jnp.array([50.0, 50.0]), jnp.array([2.0, 2.0]), jnp.array([3.0, 3.0])),
        lqt.Weights(50.0 * np.eye(2), 2.0 * np.eye(2), 3.0 * np.eye(2)),
    ]
    sols = [lqt.solve(system, W, r, DT, method=method) for W in forms]
    for sol in sols[1:]:
        for a, b in zip(sol, sols[0], strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
    # S = None is S = 0
    s_none = lqt.solve(system, lqt.Weights(50.0, 2.0), r, DT, method=method)
    s_zero = lqt.solve(system, lqt.Weights(50.0, 2.0, 0.0), r, DT, method=method)
    np.testing.assert_allclose(s_none.u, s_zero.u, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(s_none.cost, s_zero.cost, rtol=1e-14)


@pytest.mark.parametrize(("bad", "match"), [
    (np.ones(2, bool), r"weights\.Q must hold real numbers.*bool"),
    ("1e4", r"weights\.Q must be a real number.*float\(\.\.\.\)"),
    (np.array(["1", "2"]), r"weights\.Q must be a real number"),
    (np.ones(2, np.float16), r"weights\.Q has dtype float16.*astype\(np\.float32\)"),
    (jnp.ones(2, jnp.bfloat16), r"weights\.Q has dtype bfloat16"),
    (np.ones(2, complex), r"weights\.Q has dtype complex"),
])
def test_weight_matrix_bad_dtype_names_field(bad, match):
    with pytest.raises(TypeError, match=match):
        weight_matrix(bad, 2, "Q", jnp.float64)


@pytest.mark.parametrize("w", [2, [1, 2], np.array([1, 2], np.int32), np.float32(2.0), (1.0, 2.0)])
def test_weight_matrix_integer_and_sequences_allowed(w):
    M = weight_matrix(w, 2, "Q", jnp.float32)
    assert M.dtype == jnp.float32 and M.shape == (2, 2)


def test_tuple_weights_message_suggests_weights():
    with pytest.raises(TypeError, match=r"weights must be an lqtjax\.Weights, got tuple.*"
                                        r"lqtjax\.Weights\(\*weights\)"):
        as_matrices((1.0, 1.0), 1, 1, jnp.float64)
