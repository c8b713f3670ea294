"""lqt.prepare / lqt.solve_plan against lqt.solve: bitwise equal solutions and status, gradients
through prepare, validation, and use under jit.

The default cases cover each method, horizon and strategy once (one compile of prepare, one of
solve_plan and one of solve per case); the full cross product is a ``long`` test.
"""

import importlib
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt

P = importlib.import_module("lqtjax.core.plan")
DT, N = 0.01, 50
SYSTEM = lqt.systems.double_integrator(2)
WEIGHTS = lqt.Weights(Q=jnp.array([400.0, 100.0]), P=1.0, S=jnp.array([30.0, 10.0]))
X0 = jnp.array([0.05, -0.1, 0.2, 0.0])
# (method, horizon, strategy, batch shape, x0 kind)
CASES = [
    ("continuous", "finite", "sequential", (2, 3), "n"),
    ("discrete", "infinite", "blocked", (3,), "batch"),
    ("continuous", "infinite_paper", "parallel", (2, 2), None),
]
FULL = [(m, h, s, (2,), "batch") for m, h, s in itertools.product(
    ("continuous", "discrete"), ("finite", "infinite", "infinite_paper"),
    ("sequential", "blocked", "parallel"))]


def reference(batch_shape, seed=0):
    rng = np.random.default_rng(seed)
    r = np.cumsum(rng.standard_normal((*batch_shape, N + 1, 2)) * 0.05, axis=-2)
    return jnp.asarray(r + np.sin(np.linspace(0, 3, N + 1))[:, None])


def initial_state(kind, batch_shape):
    if kind is None:
        return None
    if kind == "n":
        return X0
    rng = np.random.default_rng(1)
    return jnp.asarray(rng.standard_normal((*batch_shape, 4)) * 0.1)


def assert_same(got, want):
    assert got._fields == want._fields
    for name in want._fields:
        a, b = getattr(got, name), getattr(want, name)
        assert (a is None) == (b is None), name
        if b is not None:
            assert a.shape == b.shape and a.dtype == b.dtype, (name, a.shape, b.shape)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


def check_case(method, horizon, strategy, batch_shape, x0_kind, decouple=False):
    r = reference(batch_shape)
    x0 = initial_state(x0_kind, batch_shape)
    plan = lqt.prepare(SYSTEM, WEIGHTS, DT, N, method=method, horizon=horizon,
                       strategy=strategy, decouple=decouple)
    want = lqt.solve(SYSTEM, WEIGHTS, r, DT, x0, method=method, horizon=horizon,
                     strategy=strategy, decouple=decouple)
    assert_same(lqt.solve_plan(plan, r, x0), want)
    return plan


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(map(str, c[:3])))
def test_plan_solution_is_bitwise_that_of_solve(case):
    plan = check_case(*case)
    assert plan.n_steps == N and plan.method == case[0] and plan.horizon == case[1]
    assert plan.strategy == case[2] and plan.dtype == "float64" and plan.blocks is None
    np.testing.assert_array_equal(plan.R.shape, (N + 1, 4, 4))


@pytest.mark.long
@pytest.mark.parametrize("case", FULL, ids=lambda c: "-".join(map(str, c[:3])))
def test_plan_every_method_horizon_strategy(case):
    check_case(*case)


@pytest.fixture(scope="module")
def decoupled():
    return check_case("continuous", "finite", "sequential", (3,), "batch", decouple=True)


def test_decoupled_plan_equals_decoupled_solve(decoupled):
    # bitwise against lqt.solve(decouple=True) in the fixture; against the coupled solve in
    # tests/core/test_decouple.py
    assert decoupled.blocks is not None and len(decoupled.cores) == len(decoupled.blocks)
    assert decoupled.cores[0].ric.R.shape == (2, N + 1, 2, 2)  # two blocks of n = 2


@pytest.fixture(scope="module")
def plan():
    return lqt.prepare(SYSTEM, WEIGHTS, DT, N)


def test_plan_is_a_pytree_with_static_options(plan):
    leaves, treedef = jax.tree_util.tree_flatten(plan)
    assert all(isinstance(a, jax.Array) for a in leaves)
    again = jax.tree_util.tree_unflatten(treedef, leaves)
    assert again.n_steps == N and again.dt == DT and again.strategy == "sequential"
    assert lqt.plan_status(plan) == 0


def test_second_call_does_not_recompile(plan):
    r = reference((2, 3))
    lqt.solve_plan(plan, r, X0)
    size = P._solve_plan._cache_size()
    lqt.solve_plan(plan, r + 0.1, X0 * 2)
    lqt.solve_plan(lqt.prepare(SYSTEM, WEIGHTS._replace(Q=jnp.array([300.0, 100.0])), DT, N),
                   r, X0)
    assert P._solve_plan._cache_size() == size


def test_gradient_through_prepare_under_jit_matches_solve_and_finite_differences(plan):
    r = reference((2,))

    def via_plan(q):
        p = lqt.prepare(SYSTEM, lqt.Weights(q * jnp.eye(2), 1.0, WEIGHTS.S), DT, N)
        return jnp.sum(lqt.solve_plan(p, r, X0, outputs=("cost",)).cost)

    def via_solve(q):
        w = lqt.Weights(q * jnp.eye(2), 1.0, WEIGHTS.S)
        return jnp.sum(lqt.solve(SYSTEM, w, r, DT, X0, outputs=("cost",)).cost)

    q = 200.0
    g_plan = jax.jit(jax.grad(via_plan))(q)  # prepare and solve_plan inside the caller's jit
    g_solve = jax.grad(via_solve)(q)
    h = 1e-5 * q
    fd = (via_plan(q + h) - via_plan(q - h)) / (2 * h)  # direct calls: the fixture's compile
    np.testing.assert_allclose(g_plan, g_solve, rtol=1e-12)
    np.testing.assert_allclose(g_plan, fd, rtol=1e-6)


def test_reference_shape_errors_name_the_expected_shape(plan):
    with pytest.raises(ValueError, match=r"reference must have shape \(\.\.\., 51, 2\).*"
                                         r"got shape \(41, 2\)"):
        lqt.solve_plan(plan, jnp.zeros((41, 2)))
    with pytest.raises(ValueError, match=r"\(\.\.\., 51, 2\).*got shape \(3, 51, 3\)"):
        lqt.solve_plan(plan, jnp.zeros((3, 51, 3)))
    with pytest.raises(ValueError, match=r"got shape \(51,\)"):
        lqt.solve_plan(plan, jnp.zeros(51))
    with pytest.raises(ValueError, match="x0"):
        lqt.solve_plan(plan, jnp.zeros((3, 51, 2)), jnp.zeros((2, 4)))
    with pytest.raises(TypeError, match="reference"):
        lqt.solve_plan(plan, np.zeros((51, 2), bool))
    with pytest.raises(ValueError, match="outputs"):
        lqt.solve_plan(plan, jnp.zeros((51, 2)), outputs=("z",))


def test_non_plan_and_bad_options_are_rejected():
    with pytest.raises(TypeError, match="plan must be an lqtjax Plan"):
        lqt.solve_plan(SYSTEM, jnp.zeros((51, 2)))
    with pytest.raises(TypeError, match="n_steps"):
        lqt.prepare(SYSTEM, WEIGHTS, DT, 50.0)
    with pytest.raises(ValueError, match="n_steps"):
        lqt.prepare(SYSTEM, WEIGHTS, DT, 0)
    with pytest.raises(ValueError, match="strategy"):
        lqt.prepare(SYSTEM, WEIGHTS, DT, N, strategy="fast")
    with pytest.raises(TypeError, match="dtype"):
        lqt.prepare(SYSTEM, WEIGHTS, DT, N, dtype=np.int32)


def test_weight_checks_run_once_in_prepare():
    # the same checks (and messages) as lqt.solve: solve.py's _checked
    with pytest.raises(ValueError, match=r"weights\.P") as got:
        lqt.prepare(SYSTEM, lqt.Weights(Q=1.0, P=-1.0), DT, N)
    with pytest.raises(ValueError, match=r"weights\.P") as want:
        lqt.solve(SYSTEM, lqt.Weights(Q=1.0, P=-1.0), jnp.zeros((N + 1, 2)), DT)
    assert str(got.value) == str(want.value)


def test_status_bits_match_solve(plan):
    r = np.asarray(reference((2, 3))).copy()
    r[1, 2, 7, 0] = np.nan
    for fn in (lambda: lqt.solve_plan(plan, r, X0),
               lambda: lqt.solve(SYSTEM, WEIGHTS, r, DT, X0)):
        with pytest.raises(ValueError, match="reference contains NaN"):
            fn()
    # under jit nothing raises: the bits per reference, as lqt.solve's
    got = jax.jit(lambda r: lqt.solve_plan(plan, r, X0).status)(r)
    want = np.zeros((2, 3), np.int32)
    want[1, 2] = lqt.core.solution.STATUS_REFERENCE_NONFINITE
    np.testing.assert_array_equal(got, want)
