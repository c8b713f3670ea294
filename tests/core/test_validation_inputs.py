"""Input validation: scale-invariant definiteness, empty dimensions, dtypes (bool, str, object,
half precision), wrong argument types. Every rejection names the argument; valid inputs solve.

Most tests stop at the compiled solver (``no_compile``); the few that solve use
``method="discrete"`` on one small grid.
"""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core import validation as V

DT, N = 0.01, 10
DI1 = lqt.systems.double_integrator(1)  # n = 2, m = 1, p = 1
DI2 = lqt.systems.double_integrator(2)  # n = 4, m = 2, p = 2
W1 = lqt.Weights(100.0, 1.0, 1.0)
R1 = np.linspace(0.0, 1.0, N + 1)[:, None]
R2 = np.linspace(0.0, 1.0, N + 1)[:, None] * np.ones(2)
A, B, D = (np.asarray(a) for a in DI1)
DTYPES = [np.float32, np.float64]
SCALES = [10.0**e for e in range(-12, 13, 3)]


class ReachedSolver(Exception):
    """Raised by a stand-in for the compiled solver: validation let the input through."""


@pytest.fixture
def no_compile(monkeypatch):
    def fake(*args, **kwargs):
        raise ReachedSolver(kwargs)

    monkeypatch.setattr(importlib.import_module("lqtjax.core.solve"), "_solve", fake)


def rot(k, dtype=np.float64, seed=0):
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((k, k)))
    return q.astype(dtype)


def spd(eigs, dtype, seed=0):
    """R diag(eigs) R' computed in ``dtype`` (with its rounding)."""
    R = rot(len(eigs), dtype, seed)
    return (R * np.asarray(eigs, dtype)) @ R.T


def system(dtype):
    return lqt.LinearSystem(*(np.asarray(a, dtype) for a in DI2))


def solve2(weights, dtype=np.float64, **kw):
    return lqt.solve(system(dtype), weights, R2.astype(dtype), DT, method="discrete", **kw)


# ----------------------------------------------------------------------------- definiteness
@pytest.mark.parametrize("dtype", DTYPES)
def test_reported_false_rejection_float32_P_fixed(dtype):
    # was: "weights.P must be positive definite, got smallest eigenvalue 1e-4" in float32
    P = np.diag(np.array([1.0, 1e-4], dtype))
    sol = solve2(lqt.Weights(np.eye(2, dtype=dtype), P), dtype)
    assert sol.cost.dtype == dtype and np.isfinite(sol.cost)


@pytest.mark.parametrize(("Q", "dtype"), [((1e4, -1.0), np.float32), ((1e12, -0.1), np.float64),
                                          ((1e-12, -1e-20), np.float64)])
def test_reported_false_acceptance_negative_Q_fixed(Q, dtype):
    with pytest.raises(ValueError, match=r"weights\.Q must be positive semidefinite.*Q\[1,1\]"):
        solve2(lqt.Weights(np.diag(np.array(Q, dtype)), 1.0), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("scale", SCALES)
def test_valid_weights_accepted_at_every_scale(no_compile, dtype, scale):
    k = 2
    Ps = [scale * np.diag([1.0, 1e-4]), spd(scale * np.array([1.0, 1e-2]), np.float64)]
    Qs = [scale * np.diag([1e4, 1e-4]), spd(scale * np.array([1.0, 0.0]), np.float64),  # rank 1
          scale * np.diag([1.0, 0.0]), np.zeros((k, k))]
    for P in Ps:
        for Q in Qs:
            W = lqt.Weights(Q.astype(dtype), P.astype(dtype), Q.astype(dtype))
            with pytest.raises(ReachedSolver):
                solve2(W, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("scale", SCALES)
@pytest.mark.parametrize("name", ["Q", "P", "S"])
def test_relative_negative_eigenvalue_rejected_at_every_scale(dtype, scale, name):
    M = spd(scale * np.array([1.0, -1e-3]), dtype, seed=1)  # positive diagonal, indefinite
    assert np.all(np.diag(M) > 0)
    W = {"Q": lqt.Weights(M, 1.0), "P": lqt.Weights(1.0, M), "S": lqt.Weights(1.0, 1.0, M)}[name]
    what = "positive definite" if name == "P" else "positive semidefinite"
    with pytest.raises(ValueError, match=rf"weights\.{name} must be {what}: scaled by its diag"):
        solve2(W, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("scale", [1e-12, 1.0, 1e12])
def test_scaled_weights_solve_with_finite_cost(dtype, scale):
    # Q, P, S scaled together: the same gains, a cost scaled by `scale`
    Q = spd([4.0, 1.0], dtype, seed=2)
    base = solve2(lqt.Weights(Q, np.diag(np.array([1.0, 1e-2], dtype)), Q), dtype)
    W = lqt.Weights(Q * dtype(scale), np.diag(np.array([scale, 1e-2 * scale], dtype)),
                    Q * dtype(scale))
    sol = solve2(W, dtype)
    assert np.isfinite(sol.cost)
    np.testing.assert_allclose(sol.cost / scale, base.cost, rtol=1e-3 if dtype == np.float32
                               else 1e-9)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("seed", range(20))
def test_rounded_gram_weights_accepted(dtype, seed):
    # T' diag(q) T computed in dtype (asymmetric rounding, entries spanning 1e12, rank deficient)
    rng = np.random.default_rng(seed)
    T = rng.standard_normal((6, 6)).astype(dtype)
    for scale in SCALES:
        q = (scale * 10.0 ** rng.uniform(-6, 6, 6) * (np.arange(6) < 4)).astype(dtype)
        V.check_weight("weights.Q", (T.T * q) @ T, definite=False)
        R = rot(6, dtype, seed)
        q = (scale * np.array([4.0, 1.0, 0.25, 2.0, 1.0, 0.5])).astype(dtype)
        V.check_weight("weights.P", (R.T * q) @ R, definite=True)


def test_float32_numerically_singular_P_rejected_float64_accepted(no_compile):
    P = np.array([[1.0, 1.0 - 1e-7], [1.0 - 1e-7, 1.0]])
    with pytest.raises(ValueError, match=r"weights\.P must be positive definite.*float32"):
        solve2(lqt.Weights(1.0, P.astype(np.float32)), np.float32)
    with pytest.raises(ReachedSolver):
        solve2(lqt.Weights(1.0, P))


@pytest.mark.parametrize("dtype", DTYPES)
def test_relative_asymmetry(no_compile, dtype):
    eps = np.finfo(dtype).eps
    M = np.diag(np.array([1e12, 1e-12], dtype))
    M[0, 1], M[1, 0] = 0.5, 0.5 * (1 + eps)  # rounding-level relative to sqrt(M00 M11) = 1
    with pytest.raises(ReachedSolver):
        solve2(lqt.Weights(M, 1.0), dtype)
    M[1, 0] = 0.5 * (1 + 1e-3)
    with pytest.raises(ValueError, match=r"weights\.Q must be symmetric.*\(Q \+ Q\.T\) / 2"):
        solve2(lqt.Weights(M, 1.0), dtype)


def test_zero_diagonal_row_must_be_zero(no_compile):
    Q = np.array([[1.0, 1e-9], [1e-9, 0.0]])  # Q[1,1] = 0 but Q[1,0] != 0: indefinite
    with pytest.raises(ValueError, match=r"weights\.Q must be positive semidefinite"):
        solve2(lqt.Weights(Q, 1.0))
    with pytest.raises(ValueError, match=r"weights\.P must be positive definite.*P\[1,1\] = 0"):
        solve2(lqt.Weights(1.0, np.diag([1.0, 0.0])))


@pytest.mark.parametrize("dtype", DTYPES)
def test_diagnostics_numpy_and_jax_agree_under_jit(dtype):
    cases = [(np.diag([1.0, 1e-4]), True, True), (np.diag([1e4, -1.0]), False, False),
             (spd([1.0, -1e-3], np.float64), False, False), (np.diag([1.0, 0.0]), False, True),
             (np.diag([1.0, 0.0]), True, False), (np.array([[1.0, 0.5], [0.0, 1.0]]), False, False),
             (np.array([[1.0, np.nan], [np.nan, 1.0]]), False, False)]
    stack = np.stack([c[0] for c in cases]).astype(dtype)
    for definite in (False, True):
        ref = V.weight_diagnostics(stack, definite=definite, xp=np)
        dev = jax.jit(lambda M, d=definite: V.weight_diagnostics(M, definite=d, xp=jnp).ok)(
            jnp.asarray(stack))
        np.testing.assert_array_equal(np.asarray(dev), ref.ok)
        for (_, d, want), got in zip(cases, ref.ok, strict=True):
            if d == definite:
                assert bool(got) == want


# ----------------------------------------------------------------------------- empty dimensions
@pytest.mark.parametrize(("system", "match"), [
    (lqt.LinearSystem(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0))),
     r"system\.A is 0x0.*n >= 1"),
    (lqt.LinearSystem(A, np.zeros((2, 0)), D), r"system\.B has 0 columns.*m >= 1"),
    (lqt.LinearSystem(A, B, np.zeros((0, 2))), r"system\.D has 0 rows.*p >= 1"),
])
def test_empty_dimensions_rejected(system, match):
    with pytest.raises(ValueError, match=match):
        lqt.solve(system, lqt.Weights(1.0, 1.0), np.zeros((N + 1, system.D.shape[0])), DT)


def test_empty_dimensions_rejected_under_jit():
    with pytest.raises(ValueError, match=r"system\.B has 0 columns"):
        jax.jit(lambda b: lqt.solve(DI1._replace(B=b), W1, R1, DT).x)(jnp.zeros((2, 0)))


@pytest.mark.parametrize("x0", [None, np.zeros(2), np.zeros((0, 2))])
def test_zero_size_batch_allowed(x0):
    sol = lqt.solve(DI1, W1, np.zeros((0, N + 1, 1)), DT, x0, method="discrete")
    assert sol.x.shape == (0, N + 1, 2) and sol.cost.shape == (0,)


# ----------------------------------------------------------------------------- dtypes
def _inputs(where, value):
    system, weights, reference, x0 = DI1, W1, R1, None
    if where.startswith("system."):
        system = system._replace(**{where[7:]: value(np.asarray(getattr(DI1, where[7:])))})
    elif where.startswith("weights."):
        weights = weights._replace(**{where[8:]: value(np.asarray(getattr(W1, where[8:])))})
    elif where == "reference":
        reference = value(R1)
    else:
        x0 = value(np.zeros(2))
    return system, weights, reference, x0


def solve_with(where, value):
    system, weights, reference, x0 = _inputs(where, value)
    return lqt.solve(system, weights, reference, DT, x0)


WHERE = ["system.A", "system.B", "system.D", "weights.Q", "weights.P", "weights.S", "reference",
         "x0"]
HALF = [lambda a: a.astype(np.float16), lambda a: jnp.asarray(a, jnp.bfloat16)]


@pytest.mark.parametrize("where", WHERE)
@pytest.mark.parametrize("half", HALF, ids=["float16", "bfloat16"])
def test_half_precision_rejected(where, half):
    with pytest.raises(TypeError, match=rf"{where} has dtype (b?float16).*float32 or float64"
                                        r".*astype\(np\.float32\)"):
        solve_with(where, half)


@pytest.mark.parametrize("where", WHERE)
def test_bool_rejected(where):
    with pytest.raises(TypeError, match=rf"{where} must hold real numbers.*dtype bool"):
        solve_with(where, lambda a: a > 0)


@pytest.mark.parametrize("where", [w for w in WHERE if w != "reference"])
@pytest.mark.parametrize("bad", [lambda a: a.astype(object), lambda a: a.astype(str),
                                 lambda a: "1e4"], ids=["object", "str-array", "str"])
def test_non_numeric_rejected(where, bad):
    with pytest.raises(TypeError, match=rf"{where} must be a real number or a numeric array"):
        solve_with(where, bad)


@pytest.mark.parametrize("bad", [lambda a: a.astype(object), lambda a: a.astype(str),
                                 lambda a: "1e4", lambda a: a > 0, lambda a: a.astype(np.float16)],
                         ids=["object", "str-array", "str", "bool", "float16"])
def test_non_numeric_reference_check_inputs(bad):
    with pytest.raises(TypeError, match="reference"):
        V.check_inputs(DI1, W1, bad(R1), None)


@pytest.mark.xfail(reason="lqtjax.solve converts reference with jnp.asarray before any check; "
                   "needs solve.py to call _validation.check_inputs first", strict=False)
@pytest.mark.parametrize("bad", [lambda a: a.astype(object), lambda a: "1e4"],
                         ids=["object", "str"])
def test_non_numeric_reference_through_solve(bad):
    with pytest.raises(TypeError, match=r"reference must be a real number or a numeric array"):
        lqt.solve(DI1, W1, bad(R1), DT)


def test_string_weight_message_suggests_float():
    with pytest.raises(TypeError, match=r"weights\.Q .* got a str .*'1e4'.*float\(\.\.\.\)"):
        lqt.solve(DI1, lqt.Weights("1e4", 1.0), R1, DT)


@pytest.mark.parametrize("where", ["weights.Q", "x0", "system.A"])
def test_complex_rejected_names_argument(where):
    with pytest.raises(TypeError, match=rf"inputs must be real: {where} has dtype complex"):
        solve_with(where, lambda a: a.astype(complex))


def test_ragged_list_rejected():
    with pytest.raises(ValueError, match=r"weights\.Q must be an array or a nested list"):
        lqt.solve(DI2, lqt.Weights([[1.0], [1.0, 2.0]], 1.0), R2, DT)


def test_dtype_errors_fire_under_jit():
    with pytest.raises(TypeError, match=r"reference must hold real numbers"):
        jax.jit(lambda r: lqt.solve(DI1, W1, r, DT).x)(jnp.asarray(R1 > 0))
    with pytest.raises(TypeError, match=r"weights\.Q has dtype float16"):
        jax.jit(lambda q: lqt.solve(DI1, lqt.Weights(q, 1.0), R1, DT).x)(jnp.float16(1.0))
    with pytest.raises(TypeError, match=r"x0 has dtype bfloat16"):
        jax.jit(lambda x0: lqt.solve(DI1, W1, R1, DT, x0).x)(jnp.zeros(2, jnp.bfloat16))


@pytest.mark.parametrize(("weights", "reference", "x0"), [
    (lqt.Weights(100, 1, 1), np.round(R1 * 10).astype(np.int32), np.zeros(2, np.int64)),
    (lqt.Weights([100.0], [[1.0]], (1.0,)), R1.tolist(), [0.0, 0.0]),
    (lqt.Weights(np.float32(100.0), 1, None), R1.astype(np.float32), (0, 0)),
    (lqt.Weights(jnp.asarray(100.0), np.uint8(1)), jnp.asarray(R1), None),
])
def test_integer_list_scalar_inputs_still_solve(weights, reference, x0):
    sol = lqt.solve(DI1, weights, reference, DT, x0, method="discrete")
    assert np.all(np.isfinite(sol.cost))


# ----------------------------------------------------------------------------- argument types
@pytest.mark.parametrize("weights", [{"Q": 1.0, "P": 1.0}, (1.0, 1.0), None, 1.0])
def test_weights_wrong_type(weights):
    with pytest.raises(TypeError, match=r"weights must be an lqtjax\.Weights, got .*Weights\("):
        lqt.solve(DI1, weights, R1, DT)
    with pytest.raises(TypeError, match=r"weights must be an lqtjax\.Weights"):
        V.check_inputs(DI1, weights, R1)


def test_check_inputs_accepts_valid():
    V.check_inputs(DI1, W1, R1, None)
    V.check_inputs(DI1, lqt.Weights([1, 2], 1), R1.tolist(), (0.0, 0.0))
    with pytest.raises(TypeError, match=r"system must be an lqtjax\.LinearSystem"):
        V.check_inputs((A, B, D), W1, R1)
