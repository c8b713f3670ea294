"""The batched iteration of ``lqt.ilqt`` (lqtjax/core/ilqt_batch.py, the batch last) against
the per-path iteration ``jax.vmap``-ed over the same batch (the batch-first layout it replaced):
the same iterations, statuses and numbers on random batches; the lanes layout of the LQ passes
(lqtjax/core/tv_passes.py) against the one-problem passes; the reverse mode against the
``vmap``-ed one and central differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core import ilqt as I
from lqtjax.core import ilqt_batch as bt
from lqtjax.core import tv_passes as tp

DT, N, B = 0.05, 20, 5
PEND = lqt.nonlinear.pendulum(DT)
ARM = lqt.nonlinear.two_link_arm(DT)


def _rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


def pendulum_batch(rng):
    t = np.linspace(0, 1, N + 1)
    a, ph = rng.uniform(0.5, 2.5, (B, 1)), rng.uniform(0, 0.5, (B, 1))
    r = np.stack([a * np.sin(np.pi * t + ph), a * np.pi * np.cos(np.pi * t + ph)], -1)
    W = lqt.Weights(Q=np.diag([10.0, 0.1]), P=0.01, S=np.diag([100.0, 1.0]))
    return W, r, 0.1 * rng.standard_normal((B, 2)), 0.3 * rng.standard_normal((B, N, 1))


def tip(x):
    return jnp.stack([jnp.sin(x[0]), -jnp.cos(x[0])])


def _vmapped(step, W, r, x0, u0, **kw):
    """One path per call, ``vmap``-ed: the per-path iteration on the batch's leading axis."""
    return jax.vmap(lambda r, x0, u0: lqt.ilqt(step, W, r, x0, u0, **kw))(r, x0, u0)


def _assert_same(batch, ref, tol=1e-12):
    np.testing.assert_array_equal(batch.status, ref.status)
    np.testing.assert_array_equal(batch.iterations, ref.iterations)
    for name in ("x", "u", "y", "K", "cost"):
        assert _rel(getattr(batch, name), getattr(ref, name)) < tol, name


@pytest.mark.parametrize("case", ["pendulum", "tip_output",
                                  pytest.param("arm_weights_per_path", marks=pytest.mark.long)])
def test_batch_last_equals_vmapped_per_path(case):
    """Random references, x0 and u_init; the pendulum's batch has a NaN path (NON_FINITE, the
    others unaffected)."""
    rng = np.random.default_rng(21)
    W, r, x0, u0 = pendulum_batch(rng)
    step, kw = PEND, {}
    if case == "pendulum":
        r[3, 5, 1] = np.nan
    if case == "tip_output":
        r = np.stack([np.sin(r[..., 0]), -np.cos(r[..., 0])], -1)
        W, kw = lqt.Weights(Q=10.0, P=0.01, S=100.0), {"output": tip}
    if case == "arm_weights_per_path":
        step = ARM
        t = np.linspace(0, 1, N + 1)[None, :, None]
        q = np.array([-np.pi / 2, 0.0]) + t * rng.uniform([0.5, -1.0], [2.0, 1.5], (B, 1, 2))
        r = np.concatenate([q, np.broadcast_to(np.gradient(q, DT, axis=1), q.shape)], -1)
        x0, u0 = r[:, 0].copy(), np.zeros((B, N, 2))
        q_scale = rng.uniform(0.5, 2.0, B)[:, None, None, None]
        W = lqt.Weights(Q=q_scale * np.diag([100.0, 100.0, 0.1, 0.1]) * np.ones((N + 1, 1, 1)),
                        P=np.full((B, N, 2, 2), 0.01 * np.eye(2)), S=np.diag([1e3, 1e3, 1, 1]))
        sol = lqt.ilqt(step, W, r, x0, u0)
        ref = jax.vmap(lambda Q, P, r, x0, u0: lqt.ilqt(step, lqt.Weights(Q, P, W.S), r, x0, u0))(
            W.Q, W.P, r, x0, u0)
    else:
        sol = lqt.ilqt(step, W, r, x0, u0, **kw)
        ref = _vmapped(step, W, r, x0, u0, **kw)
    want = np.where(np.isnan(r).any(axis=(1, 2)), I.NON_FINITE, I.CONVERGED)
    np.testing.assert_array_equal(sol.status, want)
    assert len(set(np.asarray(sol.iterations).tolist())) > 1  # paths stop on their own
    ok = want == I.CONVERGED
    _assert_same(jax.tree.map(lambda a: a[ok], sol), jax.tree.map(lambda a: a[ok], ref))
    np.testing.assert_array_equal(sol.iterations, ref.iterations)
    np.testing.assert_array_equal(sol.status, ref.status)


@pytest.mark.long
def test_statuses_per_path_and_max_iter():
    """A NaN path, a path that stops at max_iter and converged ones in one batch: each path's
    status and iterations as the per-path iteration gives them."""
    W, r, x0, u0 = pendulum_batch(np.random.default_rng(3))
    r[1, 4, 0] = np.nan
    settings = lqt.ILQTSettings(max_iter=4)
    sol = lqt.ilqt(PEND, W, r, x0, u0, settings=settings)
    ref = _vmapped(PEND, W, r, x0, u0, settings=settings)
    np.testing.assert_array_equal(sol.status, ref.status)
    assert {I.NON_FINITE, I.MAX_ITER} <= set(np.asarray(sol.status).tolist())
    np.testing.assert_array_equal(sol.iterations, ref.iterations)
    ok = np.asarray(sol.status) != I.NON_FINITE
    assert _rel(sol.u[ok], ref.u[ok]) < 1e-12


def _passes_one(A, B, W, P, c, w, u_ref, h_N, x0, R_N):
    g = tp.riccati_pass(A, B, W, P, R_N)
    h, k = tp.affine_pass(A, B, c, w, P, u_ref, g, h_N)
    return g.R, g.K, h, k, *tp.forward_pass(A, B, c, g.K, k, x0)


def _passes_lanes(A, B, W, P, c, w, u_ref, h_N, x0, R_N):
    """The batch moved last; R_N shared by the lanes (a lane axis of 1)."""
    A, B, W, P, c, w, u_ref, h_N, x0 = (jnp.moveaxis(v, 0, -1)
                                         for v in (A, B, W, P, c, w, u_ref, h_N, x0))
    g = tp.riccati_pass(A, B, W, P, R_N[..., None], tp.LANES)
    h, k = tp.affine_pass(A, B, c, w, P, u_ref, g, h_N, tp.LANES)
    out = (g.R, g.K, h, k, *tp.forward_pass(A, B, c, g.K, k, x0, tp.LANES))
    return [jnp.moveaxis(v, -1, 0) for v in out]


@pytest.mark.parametrize("n, m", [(4, 2), pytest.param(2, 9, marks=pytest.mark.long)])
def test_lane_passes_equal_one_problem_passes(n, m):
    """riccati/affine/forward passes in LANES (L problems, the batch last) against the ONE
    layout vmap-ed; m > 8 takes the library solve."""
    rng = np.random.default_rng(0)
    L = 6
    A = np.eye(n) + 0.1 * rng.standard_normal((L, N, n, n))
    Bm = rng.standard_normal((L, N, n, m))
    G = rng.standard_normal((L, N, n, n))
    W = np.einsum("lkij,lkhj->lkih", G, G)
    P = np.broadcast_to(np.eye(m) + 0.1 * np.ones((m, m)), (L, N, m, m))
    c, w = rng.standard_normal((L, N, n)), rng.standard_normal((L, N, n))
    u_ref, h_N, x0 = (rng.standard_normal(s) for s in ((L, N, m), (L, n), (L, n)))
    args = (A, Bm, W, P, c, w, u_ref, h_N, x0)
    got = jax.jit(_passes_lanes)(*args, np.eye(n))
    want = jax.jit(jax.vmap(_passes_one, in_axes=(*[0] * 9, None)))(*args, np.eye(n))
    for name, a, b in zip("R K h k x u".split(), got, want, strict=True):
        assert _rel(a, b) < 1e-12, name


@pytest.mark.long
def test_gradient_of_a_batch_matches_vmap_and_central_differences():
    """The reverse mode of a batch (the per-path implicit gradient vmap-ed; a weight shared by
    the paths gets the sum of their cotangents) equals that of the vmap-ed per-path solve, and
    central differences."""
    W, r, x0, u0 = pendulum_batch(np.random.default_rng(5))
    cu = np.random.default_rng(6).standard_normal((B, N, 1))

    def L(q, r, batched=True):
        Wq = W._replace(Q=q * W.Q)
        sol = lqt.ilqt(PEND, Wq, r, x0, u0) if batched else _vmapped(PEND, Wq, r, x0, u0)
        return jnp.vdot(cu, sol.u)

    g_q, g_r = jax.grad(L, argnums=(0, 1))(1.0, r)
    v_q, v_r = jax.grad(lambda q, r: L(q, r, batched=False), argnums=(0, 1))(1.0, r)
    np.testing.assert_allclose(g_q, v_q, rtol=1e-10)
    assert _rel(g_r, v_r) < 1e-10
    eps = 1e-5
    np.testing.assert_allclose(g_q, (L(1 + eps, r) - L(1 - eps, r)) / (2 * eps), rtol=1e-6)

    def L_mass(mass, batched=True):  # a traced value the step closes over (Problem.params)
        step = lqt.nonlinear.pendulum(DT, mass=mass)
        sol = lqt.ilqt(step, W, r, x0, u0) if batched else _vmapped(step, W, r, x0, u0)
        return jnp.vdot(cu, sol.u)

    np.testing.assert_allclose(jax.grad(L_mass)(1.2),
                               jax.grad(lambda m: L_mass(m, batched=False))(1.2), rtol=1e-10)


def test_float32_batch():
    W, r, x0, u0 = pendulum_batch(np.random.default_rng(7))
    f32 = [np.asarray(a, np.float32) for a in (r, x0, u0)]
    W32 = lqt.Weights(*(np.asarray(w, np.float32) for w in W))
    sol = lqt.ilqt(PEND, W32, *f32)
    assert all(a.dtype == jnp.float32 for a in (sol.x, sol.u, sol.K, sol.cost))
    np.testing.assert_array_equal(sol.status, I.CONVERGED)
    np.testing.assert_allclose(sol.cost, lqt.ilqt(PEND, W, r, x0, u0).cost, rtol=1e-4)


def test_status_codes_are_ilqt_s():
    assert (bt.CONVERGED, bt.MAX_ITER, bt.LINE_SEARCH_FAILED, bt.NON_FINITE) == (
        I.CONVERGED, I.MAX_ITER, I.LINE_SEARCH_FAILED, I.NON_FINITE)
