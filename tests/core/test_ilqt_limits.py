"""``lqt.ilqt(..., u_limits=(lo, hi))`` (lqtjax/core/ilqt_limits.py): box limits on the inputs.

Oracles: for a linear step, the dense box-constrained QP in the stacked u (written out here and
solved by SciPy's bounded-variable least squares, an exact active-set method); for the pendulum,
SciPy's L-BFGS-B on the stacked u with the bounds (the rollout and cost written here); limits
that never bind against the unlimited solve; per-path limits against one-by-one solves; the
implicit gradient through the active set against central differences; float32; bad limits.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from exact import zoh_np
from ilqt_problems import DT, PEND, N, pendulum_problem
from ilqt_problems import rel as _rel

import lqtjax as lqt
from lqtjax.core import ilqt as I

TAU = 8.0  # the pendulum's torque limit [N m]: the unlimited optimum needs up to 31; 14 of
#           the 30 inputs of the limited one are held at it


def dense_box_qp(Ad, Bd, D, Q, P, S, r, x0, lo, hi):
    """The linear problem as ``min 1/2 u'Hu + g'u`` over the stacked u with ``lo <= u <= hi``,
    solved as the bounded least squares ``|L'u + L^-1 g|^2 / 2`` (``H = L L'``) by BVLS."""
    n, m = Bd.shape
    G, xf = np.zeros((n, N * m)), x0.copy()
    H, g, c = np.kron(np.eye(N), P), np.zeros(N * m), 0.0
    for k in range(N + 1):
        Wk, Ck, e = (Q if k < N else S), D @ G, D @ xf - r[k]
        H += Ck.T @ Wk @ Ck
        g += Ck.T @ Wk @ e
        c += 0.5 * e @ Wk @ e
        if k < N:
            G = Ad @ G
            G[:, k * m:(k + 1) * m] += Bd
            xf = Ad @ xf
    L = np.linalg.cholesky(H)
    res = scipy.optimize.lsq_linear(L.T, -scipy.linalg.solve_triangular(L, g, lower=True),
                                    bounds=(np.tile(lo, N), np.tile(hi, N)), method="bvls",
                                    tol=1e-15)
    return res.x.reshape(N, m), 0.5 * res.x @ H @ res.x + g @ res.x + c


def test_linear_step_equals_dense_box_qp():
    rng = np.random.default_rng(0)
    n, m, p = 3, 2, 2
    A, B = 0.5 * rng.standard_normal((n, n)), rng.standard_normal((n, m))
    D = rng.standard_normal((p, n))
    Ad, Bd = zoh_np(A, B, DT)
    Q, P, S = np.diag([5.0, 2.0]), np.diag([0.1, 0.3]), np.diag([3.0, 1.0])
    r = np.cumsum(0.5 * rng.standard_normal((N + 1, p)), axis=0)
    x0 = rng.standard_normal(n)
    lo, hi = np.array([-2.0, -3.0]), np.array([2.5, 1.0])  # the unlimited u: 0..8.5, -4.4..0.3
    sol = lqt.ilqt(lambda x, u: Ad @ x + Bd @ u, lqt.Weights(Q, P, S), r, x0,
                   np.zeros((N, m)), output=D, u_limits=(lo, hi))
    u_qp, J_qp = dense_box_qp(Ad, Bd, D, Q, P, S, r, x0, lo, hi)
    at_bound = (np.isclose(u_qp, lo) | np.isclose(u_qp, hi)).sum()
    assert 5 < at_bound < N * m - 5  # active and free inputs
    assert sol.status == I.CONVERGED and sol.iterations > 1
    assert np.all(sol.u >= lo) and np.all(sol.u <= hi)  # exactly
    assert _rel(sol.u, u_qp) < 1e-8
    np.testing.assert_allclose(sol.cost, J_qp, rtol=1e-12)
    warm = lqt.ilqt(lambda x, u: Ad @ x + Bd @ u, lqt.Weights(Q, P, S), r, x0,
                    np.asarray(sol.u), output=D, u_limits=(lo, hi))
    assert warm.status == I.CONVERGED and warm.iterations == 0  # no step from the optimum


def rolled_out_cost(W, r, x0):
    """J(u) of the pendulum's stacked u (N,), written independently of lqtjax."""
    Q, S = jnp.asarray(W.Q), jnp.asarray(W.S)

    def J(u):
        def step(x, u_k):
            x1 = PEND(x, u_k[None])
            return x1, x1

        xs = jnp.concatenate([jnp.asarray(x0)[None], jax.lax.scan(step, jnp.asarray(x0), u)[1]])
        e = xs - r
        return 0.5 * (jnp.sum((e[:N] @ Q) * e[:N]) + W.P * jnp.sum(u ** 2) + e[N] @ S @ e[N])

    return jax.jit(jax.value_and_grad(J))


def test_pendulum_matches_l_bfgs_b():
    W, r, x0 = pendulum_problem()
    sol = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)), u_limits=(-TAU, TAU))
    assert sol.status == I.CONVERGED
    u = np.asarray(sol.u)[:, 0]
    assert np.abs(u).max() == TAU and (np.abs(u) == TAU).sum() >= 3  # exactly at the bound
    vg = rolled_out_cost(W, r, x0)
    res = scipy.optimize.minimize(lambda u: [np.asarray(a) for a in vg(u)], np.zeros(N),
                                  jac=True, method="L-BFGS-B", bounds=[(-TAU, TAU)] * N,
                                  options=dict(ftol=1e-15, gtol=1e-11, maxiter=5000))
    np.testing.assert_allclose(sol.cost, res.fun, rtol=1e-6)
    assert sol.cost <= res.fun * (1 + 1e-12)
    assert _rel(u, res.x) < 1e-4
    # KKT: the gradient vanishes on the free inputs and pushes outward on the held ones
    grad = np.asarray(vg(u)[1])
    held = np.abs(u) == TAU
    assert np.abs(grad[~held]).max() < 1e-7 * np.abs(grad).max()
    assert np.all(grad[held] * np.sign(u[held]) < 0)


def test_limits_that_do_not_bind_change_nothing():
    W, r, x0 = pendulum_problem()
    free = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)))
    for limits in ((-1e3, 1e3), (-np.inf, np.inf)):
        sol = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)), u_limits=limits)
        assert sol.status == I.CONVERGED and sol.iterations == free.iterations
        for name in ("x", "u", "K", "cost"):
            np.testing.assert_allclose(getattr(sol, name), getattr(free, name), rtol=1e-10,
                                       atol=1e-12, err_msg=name)


def test_per_path_limits_equal_one_by_one():
    """Limits per path and step ``(3, N, 1)``, broadcast against one reference: each path as
    its own solve, with its own iteration count; a traced empty box is LIMITS_INVALID."""
    W, r, x0 = pendulum_problem()
    hi = np.stack([np.full((N, 1), 3.0), np.full((N, 1), 5.0),
                   np.where(np.arange(N)[:, None] < N // 2, 2.5, 100.0)])
    batch = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)), u_limits=(-hi, hi))
    np.testing.assert_array_equal(batch.status, I.CONVERGED)
    assert len(set(np.asarray(batch.iterations).tolist())) > 1
    assert np.all(np.abs(batch.u) <= hi)
    for b in range(3):
        one = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)), u_limits=(-hi[b], hi[b]))
        assert one.iterations == batch.iterations[b]
        np.testing.assert_allclose(batch.u[b], one.u, rtol=1e-9, atol=1e-12)
    status = jax.jit(lambda lo, hi: lqt.ilqt(PEND, W, r, x0, jnp.zeros((N, 1)),
                                             u_limits=(lo, hi)).status)
    empty = hi.copy()
    empty[1, 3] = -9.0  # path 1: lo > hi at step 3, seen only under jit
    np.testing.assert_array_equal(status(-hi, empty), [I.CONVERGED, I.LIMITS_INVALID,
                                                       I.CONVERGED])


@pytest.mark.long
def test_gradients_through_the_active_set_match_central_differences():
    """d/dtheta of a functional of u* with limits active: weights, reference and the bound."""
    W, r, x0 = pendulum_problem()
    rng = np.random.default_rng(1)
    cu = rng.standard_normal((N, 1))

    def L(q_scale, r, tau):
        sol = lqt.ilqt(PEND, W._replace(Q=q_scale * W.Q), r, x0, jnp.zeros((N, 1)),
                       u_limits=(-tau, tau))
        return jnp.vdot(cu, sol.u) + jnp.vdot(cu[:, 0], sol.x[1:, 0])

    g_q, g_r, g_tau = jax.grad(L, argnums=(0, 1, 2))(1.0, r, TAU)
    eps = 1e-6
    np.testing.assert_allclose(g_q, (L(1 + eps, r, TAU) - L(1 - eps, r, TAU)) / (2 * eps),
                               rtol=1e-5)
    d = rng.standard_normal(r.shape)
    fd = (L(1.0, r + eps * d, TAU) - L(1.0, r - eps * d, TAU)) / (2 * eps)
    np.testing.assert_allclose(jnp.vdot(g_r, d), fd, rtol=1e-5)
    fd = (L(1.0, r, TAU + eps) - L(1.0, r, TAU - eps)) / (2 * eps)
    np.testing.assert_allclose(g_tau, fd, rtol=1e-5)
    assert abs(g_tau) > 1e-3


def test_float32():
    W, r, x0 = pendulum_problem()
    W32 = lqt.Weights(*(np.asarray(w, np.float32) for w in W))
    sol = lqt.ilqt(PEND, W32, r.astype(np.float32), x0.astype(np.float32),
                   np.zeros((N, 1), np.float32), u_limits=(-TAU, TAU))
    assert all(a.dtype == jnp.float32 for a in (sol.x, sol.u, sol.K, sol.cost))
    assert sol.status == I.CONVERGED
    assert np.abs(sol.u).max() == np.float32(TAU)  # in the box exactly
    sol64 = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)), u_limits=(-TAU, TAU))
    np.testing.assert_allclose(sol.cost, sol64.cost, rtol=1e-4)
    assert _rel(sol.u, np.asarray(sol64.u)) < 1e-2


@pytest.mark.parametrize("limits, error, match", [
    ((3.0, -3.0), ValueError, r"u_limits: lo must be <= hi, got lo = 3.0 > hi = -3.0"),
    ((-np.ones((N, 1)), np.r_[np.ones(4), -2 * np.ones(N - 4)][:, None]), ValueError,
     r"lo = -1.0 > hi = -2.0 at index \[4, 0\]"),
    ((np.zeros(2), 1.0), ValueError, r"u_limits\[0\] \(lo\) must have shape \(\), \(1,\) \(per "
     r"input\), \(30, 1\) \(per step\) or \(\.\.\., 30, 1\) \(per path\), got \(2,\)"),
    ((-1.0, np.full((N + 1, 1), 1.0)), ValueError, r"u_limits\[1\] \(hi\) must have shape"),
    ((np.nan, 1.0), ValueError, r"u_limits\[0\] \(lo\) must not be NaN"),
    ((np.zeros((2, N, 1)), np.ones((3, N, 1))), ValueError, r"u_limits: the batch axes"),
    ([1.0], TypeError, r"u_limits must be a pair \(lo, hi\)"),
    (("a", 1.0), TypeError, r"u_limits\[0\] \(lo\)"),
    ((-1.0, None), TypeError, r"u_limits\[1\] \(hi\) must be a number or an array, got None"),
])
def test_bad_limits_raise(limits, error, match):
    W, r, x0 = pendulum_problem()
    with pytest.raises(error, match=match):
        lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)), u_limits=limits)


def test_limits_batch_must_broadcast_with_the_paths():
    W, r, x0 = pendulum_problem()
    with pytest.raises(ValueError, match=r"u_limits: batch axes \(2,\) do not broadcast with "
                       r"the inputs' \(3,\)"):
        lqt.ilqt(PEND, W, np.stack([r] * 3), x0, np.zeros((N, 1)),
                 u_limits=(-np.ones((2, N, 1)), 1.0))


@pytest.mark.long
def test_arm_per_joint_limits_match_l_bfgs_b():
    """The 2-link arm (m = 2) with limits per joint at 60 % of its unlimited peaks."""
    arm = lqt.nonlinear.two_link_arm(DT)
    t = np.linspace(0, 1, N + 1)[:, None]
    q = np.array([-np.pi / 2, 0.0]) + t * np.array([1.8, 1.2])
    r = np.concatenate([q, np.broadcast_to([1.8, 1.2], q.shape)], -1)
    W = lqt.Weights(Q=np.diag([100.0, 100.0, 0.1, 0.1]), P=0.01,
                    S=np.diag([1000.0, 1000.0, 1.0, 1.0]))
    free = lqt.ilqt(arm, W, r, r[0], np.zeros((N, 2)))
    hi = 0.6 * np.abs(np.asarray(free.u)).max(0)
    sol = lqt.ilqt(arm, W, r, r[0], np.zeros((N, 2)), u_limits=(-hi, hi))
    assert sol.status == I.CONVERGED and np.all(np.abs(sol.u) <= hi)
    assert np.all(np.sum(np.abs(sol.u) == hi, axis=0) >= 2)  # both joints held somewhere
    Q, S = jnp.asarray(W.Q), jnp.asarray(W.S)

    def J(u_flat):
        u = u_flat.reshape(N, 2)
        xs = jnp.concatenate([jnp.asarray(r[0])[None], jax.lax.scan(
            lambda x, u_k: (arm(x, u_k), arm(x, u_k)), jnp.asarray(r[0]), u)[1]])
        e = xs - r
        return 0.5 * (jnp.sum((e[:N] @ Q) * e[:N]) + W.P * jnp.sum(u ** 2) + e[N] @ S @ e[N])

    vg = jax.jit(jax.value_and_grad(J))
    res = scipy.optimize.minimize(lambda u: [np.asarray(a) for a in vg(u)], np.zeros(2 * N),
                                  jac=True, method="L-BFGS-B", bounds=list(zip(
                                      np.tile(-hi, N), np.tile(hi, N), strict=True)),
                                  options=dict(ftol=1e-15, gtol=1e-11, maxiter=5000))
    np.testing.assert_allclose(sol.cost, res.fun, rtol=1e-6)
    assert _rel(sol.u, res.x.reshape(N, 2)) < 1e-3
