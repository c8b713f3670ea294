"""Bad input raises the documented errors, with messages naming the offending argument.

Every error here is raised before anything is compiled (shape errors at trace time, value
errors eagerly on concrete inputs), so these tests are cheap.
"""

import importlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt

DT, N = 0.01, 10
DI1 = lqt.systems.double_integrator(1)  # n = 2, m = 1, p = 1
DI2 = lqt.systems.double_integrator(2)  # n = 4, m = 2, p = 2
W1 = lqt.Weights(100.0, 1.0, 1.0)
R1 = np.linspace(0.0, 1.0, N + 1)[:, None]
R2 = np.zeros((N + 1, 2))
A, B, D = (np.asarray(a) for a in DI1)


class ReachedSolver(Exception):
    """Raised by a stand-in for the compiled solver: validation let the input through."""


@pytest.fixture
def no_compile(monkeypatch):
    def fake(*args, **kwargs):
        raise ReachedSolver(kwargs)

    monkeypatch.setattr(importlib.import_module("lqtjax.core.solve"), "_solve", fake)


def solve1(system=DI1, weights=W1, reference=R1, dt=DT, x0=None, **kw):
    return lqt.solve(system, weights, reference, dt, x0, **kw)


def solve2(weights, **kw):
    return lqt.solve(DI2, weights, R2, DT, **kw)


# ----------------------------------------------------------------------------- shapes
@pytest.mark.parametrize(("system", "match"), [
    (lqt.LinearSystem(np.ones((2, 3)), B, D), r"system\.A"),
    (lqt.LinearSystem(np.ones((1, 2, 2)), B, D), r"system\.A"),
    (lqt.LinearSystem(A, np.ones((3, 1)), D), r"system\.B"),
    (lqt.LinearSystem(A, np.ones(2), D), r"system\.B"),
    (lqt.LinearSystem(A, B, np.ones((1, 3))), r"system\.D"),
    (lqt.LinearSystem(A, B, np.ones(2)), r"system\.D"),
])
def test_system_shapes(system, match):
    with pytest.raises(ValueError, match=match):
        solve1(system=system)


def test_system_type():
    with pytest.raises(TypeError, match="system"):
        solve1(system=(A, B, D))


@pytest.mark.parametrize(("weights", "match"), [
    (lqt.Weights(np.ones(2), 1.0), r"weights\.Q"),
    (lqt.Weights(np.ones((2, 2)), 1.0), r"weights\.Q"),
    (lqt.Weights(np.ones((1, 1, 1)), 1.0), r"weights\.Q"),
    (lqt.Weights(1.0, np.ones(2)), r"weights\.P"),
    (lqt.Weights(1.0, np.eye(2)), r"weights\.P"),
    (lqt.Weights(1.0, 1.0, np.ones(3)), r"weights\.S"),
    (lqt.Weights(1.0, 1.0, np.eye(2)), r"weights\.S"),
])
def test_weight_shapes(weights, match):
    with pytest.raises(ValueError, match=match):
        solve1(weights=weights)


@pytest.mark.parametrize("reference", [
    np.zeros((N + 1, 2)),  # p = 2 for a 1-output plant
    np.zeros(N + 1),  # no output axis
    np.zeros((N + 1, 1, 1, 3)),
])
def test_reference_shape(reference):
    with pytest.raises(ValueError, match="reference"):
        solve1(reference=reference)


@pytest.mark.parametrize("n_samples", [0, 1])
def test_fewer_than_two_samples(n_samples):
    with pytest.raises(ValueError, match=r"reference must have at least 2 samples"):
        solve1(reference=np.zeros((n_samples, 1)))
    with pytest.raises(ValueError, match=r"reference must have at least 2 samples"):
        solve1(reference=np.zeros((3, n_samples, 1)))


@pytest.mark.parametrize(("ref_shape", "x0_shape"), [
    ((N + 1, 1), (3,)),
    ((N + 1, 1), (2, 2)),  # a batch of x0 for an unbatched reference
    ((3, N + 1, 1), (2, 2)),  # (2, 2) does not broadcast to (3, 2)
    ((3, N + 1, 1), (4, 3, 2)),  # more batch axes than the reference
])
def test_x0_shape(ref_shape, x0_shape):
    with pytest.raises(ValueError, match="x0"):
        solve1(reference=np.zeros(ref_shape), x0=np.zeros(x0_shape))


# ----------------------------------------------------------------------------- definiteness
@pytest.mark.parametrize(("P", "match"), [
    (np.array([[1.0, 0.5], [0.0, 1.0]]), r"weights\.P must be symmetric"),
    (np.array([[1.0, 2.0], [2.0, 1.0]]), r"weights\.P must be positive definite"),
    (np.diag([1.0, 0.0]), r"weights\.P must be positive definite"),
    (0.0, r"weights\.P must be positive definite"),
    (-1.0, r"weights\.P must be positive definite"),
    (np.array([1.0, -1.0]), r"weights\.P must be positive definite"),
])
def test_P_symmetric_positive_definite(P, match):
    with pytest.raises(ValueError, match=match):
        solve2(lqt.Weights(1.0, P))


@pytest.mark.parametrize("name", ["Q", "S"])
@pytest.mark.parametrize(("M", "what"), [
    (np.array([[1.0, 0.5], [0.0, 1.0]]), "symmetric"),
    (np.array([[1.0, 2.0], [2.0, 1.0]]), "positive semidefinite"),
    (np.diag([1.0, -1e-3]), "positive semidefinite"),
    (-1.0, "positive semidefinite"),
])
def test_Q_S_symmetric_psd(name, M, what):
    weights = lqt.Weights(M, 1.0, 0.0) if name == "Q" else lqt.Weights(1.0, 1.0, M)
    with pytest.raises(ValueError, match=rf"weights\.{name} must be {what}"):
        solve2(weights)


def test_uniformly_small_weights_accepted(no_compile):
    with pytest.raises(ReachedSolver):
        lqt.solve(DI1, lqt.Weights(1e-10, 1e-14), R1, DT, method="discrete")


# ----------------------------------------------------------------------------- finite values
def _with_bad(where, bad):
    system, weights, reference, x0 = DI1, W1, R1, np.zeros(2)

    def poison(a):
        a = np.array(a, dtype=float)
        a.flat[a.size // 2] = bad
        return a

    if where.startswith("system."):
        field = where.split(".")[1]
        system = system._replace(**{field: poison(getattr(system, field))})
    elif where.startswith("weights."):
        field = where.split(".")[1]
        weights = weights._replace(**{field: poison(getattr(weights, field))})
    elif where == "reference":
        reference = poison(reference)
    else:
        x0 = poison(x0)
    return system, weights, reference, x0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["system.A", "system.B", "system.D", "weights.Q", "weights.P",
                                   "weights.S", "reference", "x0"])
def test_nan_inf_rejected(where, bad):
    system, weights, reference, x0 = _with_bad(where, bad)
    with pytest.raises(ValueError, match=re.escape(where) + " contains NaN or inf"):
        lqt.solve(system, weights, reference, DT, x0)


# ----------------------------------------------------------------------------- dt and options
@pytest.mark.parametrize("dt", [0.0, -1.0, -0.0, np.nan, np.inf, -np.inf])
def test_dt_not_positive_finite(dt):
    with pytest.raises(ValueError, match="dt must be a positive finite float"):
        solve1(dt=dt)


@pytest.mark.parametrize("dt", ["abc", None, [0.01], 0.01 + 0.0j])
def test_dt_not_a_number(dt):
    # documented "ValueError / TypeError": a non-number dt is a TypeError
    with pytest.raises(TypeError, match="dt must be a positive finite float"):
        solve1(dt=dt)


@pytest.mark.parametrize("dt", ["0.01", True])
def test_dt_string_or_bool_rejected(no_compile, dt):
    with pytest.raises(TypeError, match="dt must be a positive finite float"):
        solve1(dt=dt, method="discrete")


def test_x0_must_have_n_states():
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\)"):
        solve1(x0=np.zeros(1))


def test_complex_reference_rejected():
    with pytest.raises(TypeError, match="inputs must be real"):
        lqt.solve(DI1, W1, R1.astype(complex), DT)


@pytest.mark.parametrize(("kw", "match"), [
    ({"method": "euler"}, "method must be one of"),
    ({"method": "Continuous"}, "method must be one of"),
    ({"horizon": "infinte"}, "horizon must be one of"),
    ({"horizon": None}, "horizon must be one of"),
])
def test_unknown_method_or_horizon(kw, match):
    with pytest.raises(ValueError, match=match):
        solve1(**kw)


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_not_stabilisable_infinite_horizon(method):
    system = lqt.LinearSystem(np.diag([1.0, -1.0]), np.array([[0.0], [1.0]]),
                              np.array([[1.0, 1.0]]))
    with pytest.raises(ValueError, match=r"\(system\.A, system\.B\) is not stabilisable"):
        solve1(system=system, horizon="infinite", method=method)


@pytest.mark.parametrize("method", ["continuous", "discrete"])
def test_unobserved_marginal_mode_infinite_horizon(method):
    with pytest.raises(ValueError, match=r"unobserved .*mode"):
        solve1(weights=lqt.Weights(0.0, 1.0), horizon="infinite", method=method)


def test_dt_too_large_for_rk4():
    # closed-loop bandwidth (q/p)^(1/4) = 100 rad/s: RK4 on (15) needs dt < ~0.014
    with pytest.raises(ValueError, match=r"dt=0\.1 is too large for method='continuous'"):
        solve1(weights=lqt.Weights(1e8, 1.0), dt=0.1)


# ----------------------------------------------------------------------------- under jit
def test_shape_errors_fire_at_trace_time_under_jit():
    with pytest.raises(ValueError, match="reference"):
        jax.jit(lambda r: solve1(reference=r).x)(jnp.zeros((N + 1, 3)))
    with pytest.raises(ValueError, match="x0"):
        jax.jit(lambda x0: solve1(x0=x0).x)(jnp.zeros(3))
    with pytest.raises(ValueError, match=r"weights\.Q"):
        jax.jit(lambda q: solve1(weights=lqt.Weights(q, 1.0)).x)(jnp.ones(2))
    with pytest.raises(ValueError, match=r"system\.B"):
        jax.jit(lambda b: solve1(system=DI1._replace(B=b)).x)(jnp.ones((3, 1)))
    with pytest.raises(ValueError, match="at least 2 samples"):
        jax.jit(lambda r: solve1(reference=r).x)(jnp.zeros((1, 1)))
    with pytest.raises(TypeError, match="dt must be a concrete"):
        jax.jit(lambda dt: solve1(dt=dt).x)(0.01)
