"""Decoupled plants (issue 8, item 3) and the direct call's fixed cost (item 4).

A block-diagonal problem solved as independent blocks (``decouple=True``) must equal the coupled
solve (``decouple=False``, the reference here; it is checked against SciPy, finite differences
and closed forms in the other suites) in every field and in its gradients. The direct call's
eager checks are cached: a repeated call on the same arrays moves no data onto the device.
"""

import importlib
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core.decouple import Block, find_blocks, group_blocks

S = importlib.import_module("lqtjax.core.solve")
V = importlib.import_module("lqtjax.core.validation")

DT, N = 0.05, 20
# the default suite runs the finite horizon of both methods (each combination compiles two
# solves; the infinite ones are the slowest to compile); LQTJAX_DECOUPLE_ALL=1 runs all four
# and the continuous gradient
ALL = os.environ.get("LQTJAX_DECOUPLE_ALL") == "1"
opt_in = pytest.mark.skipif(not ALL, reason="set LQTJAX_DECOUPLE_ALL=1")
FIELDS = ("x", "u", "y", "h", "G", "R", "cost")


def _spd(rng, k, lo):
    M = rng.standard_normal((k, k))
    return M @ M.T + lo * np.eye(k)


def block_problem(shapes, seed=0, dtype=np.float64):
    """Random blocks of ``shapes`` ((n_b, m_b, p_b), ...), full within each block (Q, P, S
    too), assembled block-diagonal and then permuted; returns (system, weights, blocks)."""
    rng = np.random.default_rng(seed)
    n, m, p = (sum(s[i] for s in shapes) for i in range(3))
    A, B, D = np.zeros((n, n)), np.zeros((n, m)), np.zeros((p, n))
    Q, P, Sw = np.zeros((p, p)), np.zeros((m, m)), np.zeros((p, p))
    ps, pu, py = rng.permutation(n), rng.permutation(m), rng.permutation(p)
    blocks, i = [], np.zeros(3, int)
    for nb, mb, pb in shapes:
        s, u, y = (perm[k:k + w] for perm, k, w in zip((ps, pu, py), i, (nb, mb, pb),
                                                           strict=True))
        A[np.ix_(s, s)] = 0.5 * rng.standard_normal((nb, nb))
        B[np.ix_(s, u)] = rng.standard_normal((nb, mb))
        D[np.ix_(y, s)] = rng.standard_normal((pb, nb))
        Q[np.ix_(y, y)] = 10.0 * _spd(rng, pb, 0.5)
        P[np.ix_(u, u)] = _spd(rng, mb, 0.5)
        Sw[np.ix_(y, y)] = _spd(rng, pb, 0.0)
        blocks.append(Block(*(tuple(sorted(int(j) for j in a)) for a in (s, u, y))))
        i += (nb, mb, pb)
    system = lqt.LinearSystem(*(a.astype(dtype) for a in (A, B, D)))
    blocks = tuple(sorted(blocks, key=lambda b: b.states[0]))
    return system, lqt.Weights(*(a.astype(dtype) for a in (Q, P, Sw))), blocks


# unequal blocks: two of one shape (different values) and one of another
SHAPES = ((2, 1, 1), (3, 2, 2), (2, 1, 1))
SYSTEM, WEIGHTS, BLOCKS = block_problem(SHAPES)
RNG = np.random.default_rng(1)
REF = np.cumsum(0.1 * RNG.standard_normal((2, N + 1, 4)), axis=-2)
X0 = RNG.standard_normal((2, 7))


def assert_close(a, b, rtol):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * max(1.0, float(np.abs(b).max())))


# ----------------------------------------------------------------------------- the structure


def test_find_blocks_of_permuted_random_blocks():
    assert find_blocks(SYSTEM, WEIGHTS) == BLOCKS
    groups = group_blocks(BLOCKS)
    assert [len(g.states) for g in groups] == [2, 1]  # the two (2, 1, 1) blocks are one group
    assert {len(g.states[0]) for g in groups} == {2, 3}


def test_find_blocks_double_integrator_in_joint_order():
    """x = [q1, q2, q3, q1', q2', q3']: joint j is states (j, 3 + j), input j, output j."""
    di = lqt.systems.double_integrator(3)
    blocks = find_blocks(di, lqt.Weights(1e4, [1.0, 2.0, 3.0], None))
    assert blocks == tuple(Block((j, 3 + j), (j,), (j,)) for j in range(3))


def test_coupling_entries_merge_blocks():
    di = lqt.systems.double_integrator(3)
    Q = np.eye(3)
    Q[0, 2] = Q[2, 0] = 0.1  # couples outputs 0 and 2
    assert find_blocks(di, lqt.Weights(Q, 1.0)) == (Block((0, 2, 3, 5), (0, 2), (0, 2)),
                                                    Block((1, 4), (1,), (1,)))
    P = np.eye(3)
    P[1, 2] = P[2, 1] = 0.1  # couples inputs 1 and 2
    assert len(find_blocks(di, lqt.Weights(1.0, P))) == 2
    S_ = np.eye(3)
    S_[0, 1] = S_[1, 0] = 0.1
    assert len(find_blocks(di, lqt.Weights(1.0, 1.0, S_))) == 2
    A = np.asarray(di.A).copy()
    A[4, 0] = 1.0  # joint 1's acceleration depends on q0
    assert len(find_blocks(di._replace(A=A), lqt.Weights(1.0, 1.0))) == 2


def test_degenerate_components_are_merged():
    """An untracked output (zero row of D) and an unused input (zero column of B) are no
    problem of their own: merged into the smallest proper block."""
    A = np.zeros((3, 3))
    B = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    D = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    blocks = find_blocks(lqt.LinearSystem(A, B, D), lqt.Weights(1.0, 1.0))
    assert blocks == (Block((0,), (0, 2), (0, 2)), Block((1, 2), (1,), (1,)))
    one = find_blocks(lqt.LinearSystem(np.zeros((1, 1)), np.ones((1, 2)), np.ones((2, 1))),
                      lqt.Weights(1.0, 1.0))
    assert one == (Block((0,), (0, 1), (0, 1)),)


def test_traced_matrices():
    """Traced scalar/diagonal weights keep the structure, a traced full one is dense, a traced
    plant gives none."""
    di = lqt.systems.double_integrator(2)
    seen = {}

    def f(q, Qm, A):
        seen["diag"] = find_blocks(di, lqt.Weights(q, q))
        seen["full"] = find_blocks(di, lqt.Weights(Qm, 1.0))
        seen["plant"] = find_blocks(di._replace(A=A), lqt.Weights(1.0, 1.0))
        return q

    jax.jit(f)(jnp.ones(2), jnp.eye(2), di.A)
    assert len(seen["diag"]) == 2 and len(seen["full"]) == 1 and seen["plant"] is None


# ----------------------------------------------------------------------------- equal to coupled


@pytest.mark.parametrize(("method", "horizon"), [
    ("continuous", "finite"), ("discrete", "finite"),
    pytest.param("continuous", "infinite", marks=opt_in),
    pytest.param("discrete", "infinite", marks=opt_in)])
def test_decoupled_equals_coupled(method, horizon, monkeypatch):
    seen = []
    real = S._solve

    def spy(*args, **kwargs):
        seen.append(kwargs["blocks"])
        return real(*args, **kwargs)

    monkeypatch.setattr(S, "_solve", spy)
    kw = dict(method=method, horizon=horizon)
    dec = lqt.solve(SYSTEM, WEIGHTS, REF, DT, X0, decouple="auto", **kw)
    ref = lqt.solve(SYSTEM, WEIGHTS, REF, DT, X0, **kw)  # default: coupled
    assert seen == [group_blocks(BLOCKS), None]
    for k in FIELDS:
        assert_close(getattr(dec, k), getattr(ref, k), 1e-10)
    assert_close(dec.t, ref.t, 0)
    np.testing.assert_array_equal(dec.status, ref.status)
    # the off-block entries are exact zeros
    mask = np.zeros((7, 7), bool)
    for b in BLOCKS:
        mask[np.ix_(b.states, b.states)] = True
    assert np.all(np.asarray(dec.R)[:, ~mask] == 0) and np.abs(np.asarray(dec.R)[:, mask]).max()


@opt_in  # 30-50 s of compilation on 2 cores: kept out of the default suite's 15 minutes
def test_float32_decoupled_matches_float64():
    system, weights, _ = block_problem(SHAPES, dtype=np.float32)
    kw = dict(method="continuous", horizon="finite")  # the reference's compile is shared
    dec = lqt.solve(system, weights, REF.astype(np.float32), DT, X0.astype(np.float32),
                    decouple=True, **kw)
    ref = lqt.solve(SYSTEM, WEIGHTS, REF, DT, X0, decouple=False, **kw)
    for k in FIELDS:
        assert getattr(dec, k).dtype == jnp.float32
        assert_close(np.asarray(getattr(dec, k), np.float64), getattr(ref, k), 1e-4)


@pytest.mark.parametrize("method", [pytest.param("continuous", marks=opt_in), "discrete"])
def test_gradients_equal_coupled(method):
    """d/d(reference, x0, diagonal Q) of a scalar of the solution: the diagonal weight is
    traced, and the solve still decouples (a vmap over the blocks)."""
    system = lqt.systems.double_integrator(2)
    ref, x0 = REF[:, :, :2], X0[:, :4]
    w = np.random.default_rng(2).standard_normal((2, N + 1, 2))

    def loss(r, x, q, decouple):
        sol = lqt.solve(system, lqt.Weights(q, [1.0, 2.0], [3.0, 0.5]), r, DT, x,
                        method=method, outputs=("u", "cost"), decouple=decouple)
        return jnp.sum(sol.u * w) + jnp.sum(sol.cost)

    args = (jnp.asarray(ref), jnp.asarray(x0), jnp.array([40.0, 90.0]))
    dec = jax.grad(loss, argnums=(0, 1, 2))(*args, True)
    ref_g = jax.grad(loss, argnums=(0, 1, 2))(*args, False)
    for a, b in zip(dec, ref_g, strict=True):
        assert_close(a, b, 1e-10)
    assert np.abs(np.asarray(dec[2])).min() > 0


def test_decouple_argument_errors():
    di = lqt.systems.double_integrator(2)
    with pytest.raises(ValueError, match="decouple must be one of"):
        lqt.solve(di, lqt.Weights(1.0, 1.0), np.zeros((3, 2)), DT, decouple="yes")
    with pytest.raises(ValueError, match=r"decouple=True, but the problem \(n=4, m=2, p=2\)"):
        lqt.solve(di, lqt.Weights(np.ones((2, 2)) + np.eye(2), 1.0), np.zeros((3, 2)), DT,
                  decouple=True)
    with pytest.raises(ValueError, match="decouple=True needs concrete system matrices"):
        jax.jit(lambda A: lqt.solve(di._replace(A=A), lqt.Weights(1.0, 1.0),
                                    np.zeros((3, 2)), DT, decouple=True).u)(di.A)


# ----------------------------------------------------------------------------- fixed cost


def test_checks_are_cached_and_rerun_on_new_values(monkeypatch):
    calls = []
    real = V.check_values
    monkeypatch.setattr(V, "check_values", lambda *a, **k: (calls.append(1), real(*a, **k)))
    di = lqt.systems.double_integrator(1)
    Q = np.array([[10.0]])
    r = jnp.zeros((N + 1, 1))
    for _ in range(3):
        lqt.solve(di, lqt.Weights(Q, 1.0), r, DT, method="discrete", outputs=("u",))
    assert len(calls) == 1
    Q[0, 0] = -1.0  # a NumPy array is keyed on its bytes: mutated in place, checked again
    with pytest.raises(ValueError, match=r"weights\.Q must be positive semidefinite"):
        lqt.solve(di, lqt.Weights(Q, 1.0), r, DT, method="discrete", outputs=("u",))
    assert len(calls) == 2


def test_repeated_direct_call_moves_nothing_to_the_device():
    """After the first call, a call on device arrays transfers nothing from the host (the
    checks and the expanded weights are cached; only the status comes back)."""
    system = lqt.systems.double_integrator(2)
    weights = lqt.Weights(1e2, 1.0)  # Python floats: expanded once, kept on the device
    r, x0 = jnp.asarray(REF[:, :, :2]), jnp.asarray(X0[:, :4])
    kw = dict(method="discrete", outputs=("u",))
    first = lqt.solve(system, weights, r, DT, x0, **kw)
    r_nan = r.at[0, 3, 1].set(jnp.nan)
    with jax.transfer_guard("disallow"):
        again = lqt.solve(system, weights, r, DT, x0, **kw)
        with pytest.raises(ValueError, match="reference contains NaN"):
            lqt.solve(system, weights, r_nan, DT, x0, **kw)
    assert_close(again.u, first.u, 0)
