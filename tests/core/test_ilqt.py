"""``lqt.ilqt`` (lqtjax/core/ilqt.py): Gauss-Newton iterative LQT on a step function.

Against ``lqt.solve_tv`` and ``lqt.solve(method="discrete")`` for a linear step (one
iteration), against a direct quasi-Newton minimisation of the rolled-out cost (SciPy's BFGS on
the stacked u, with JAX's gradient; the rollout and cost written here) for a pendulum and a
2-link arm, batched paths against one-by-one solves, the implicit gradient against central
differences of converged solves, float32, bad input and non-finite statuses.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from exact import zoh_np
from ilqt_problems import ARM, DT, PEND, N, arm_problem, pendulum_problem
from ilqt_problems import rel as _rel

import lqtjax as lqt
from lqtjax.core import ilqt as I


def test_linear_step_converges_in_one_iteration():
    """x_next = Ad x + Bd u, y = D x: one step reaches solve_tv's optimum (with u_ref) and
    lqt.solve(method="discrete")'s (dt Q, dt P: its J_d = dt/2 sum (e'Qe + u'Pu) + e_N'S e_N/2)."""
    rng = np.random.default_rng(0)
    n, m, p = 3, 2, 2
    A, B = 0.5 * rng.standard_normal((n, n)), rng.standard_normal((n, m))
    D = rng.standard_normal((p, n))
    Ad, Bd = zoh_np(A, B, DT)
    Q, P, S = np.diag([5.0, 2.0]), np.diag([0.1, 0.3]), np.diag([3.0, 1.0])
    r = np.cumsum(0.3 * rng.standard_normal((2, N + 1, p)), axis=1)
    x0 = rng.standard_normal((2, n))
    u_ref = np.stack([np.zeros((N, m)), rng.standard_normal((N, m))])
    W = lqt.Weights(DT * Q, DT * P, S)
    sol = lqt.ilqt(lambda x, u: Ad @ x + Bd @ u, W, r, x0, np.zeros((N, m)), output=D,
                   u_ref=u_ref)
    np.testing.assert_array_equal(sol.status, I.CONVERGED)
    np.testing.assert_array_equal(sol.iterations, 1)
    tv = lqt.solve_tv(lqt.TVSystem(np.broadcast_to(Ad, (N, n, n)), np.broadcast_to(Bd, (N, n, m)),
                                   D), W, r, x0, u_ref=u_ref)
    assert _rel(sol.u, np.asarray(tv.u)) < 1e-10 and _rel(sol.x, np.asarray(tv.x)) < 1e-10
    np.testing.assert_allclose(sol.cost, tv.cost, rtol=1e-12)
    assert _rel(sol.K, np.asarray(tv.K)) < 1e-10  # the LQ gains of the (linear) plant
    ref = lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(Q, P, S), r[0], DT, x0[0],
                    method="discrete", horizon="finite")
    assert _rel(sol.u[0], np.asarray(ref.u[:N])) < 1e-10  # ref.u's row N repeats u_{N-1}
    np.testing.assert_allclose(sol.cost[0], ref.cost, rtol=1e-10)


def rolled_out_cost(step, W, r, x0, m):
    """J(u) of the stacked u (N m,): rollout and cost written independently of lqtjax."""
    Q, S = jnp.asarray(W.Q), jnp.asarray(W.S)

    def J(u_flat):
        u = u_flat.reshape(N, m)
        _, xs = jax.lax.scan(lambda x, u_k: (step(x, u_k), x), jnp.asarray(x0),
                             jnp.concatenate([u, u[-1:]]))  # xs: x_0..x_N
        e = xs - r
        return 0.5 * (jnp.sum((e[:N] @ Q) * e[:N]) + W.P * jnp.sum(u ** 2) + e[N] @ S @ e[N])

    return jax.jit(jax.value_and_grad(J))


@pytest.mark.parametrize("plant", ["pendulum", pytest.param("arm", marks=pytest.mark.long)])
def test_matches_direct_minimisation(plant):
    step, (W, r, x0), m = ((PEND, pendulum_problem(), 1) if plant == "pendulum"
                           else (ARM, arm_problem(), 2))
    sol = lqt.ilqt(step, W, r, x0, np.zeros((N, m)))
    assert sol.status == I.CONVERGED and sol.iterations > 1
    vg = rolled_out_cost(step, W, r, x0, m)
    res = scipy.optimize.minimize(lambda u: [np.asarray(a) for a in vg(u)], np.zeros(N * m),
                                  jac=True, method="BFGS", options=dict(gtol=1e-9, maxiter=4000))
    np.testing.assert_allclose(sol.cost, res.fun, rtol=1e-9)
    assert _rel(sol.u, res.x.reshape(N, m)) < 1e-4
    # first-order optimality: the gradient is small beside its size at u = 0
    assert np.abs(vg(np.asarray(sol.u).ravel())[1]).max() < 1e-5 * np.abs(vg(0 * res.x)[1]).max()
    np.testing.assert_allclose(sol.x[1:], jax.vmap(step)(sol.x[:-1], sol.u), rtol=1e-13,
                               atol=1e-13)  # x is the rollout of u
    warm = lqt.ilqt(step, W, r, x0, sol.u)  # a warm start at the optimum: no step to take
    assert warm.status == I.CONVERGED and warm.iterations == 0
    np.testing.assert_array_equal(warm.u, sol.u)


def tip(x):
    """The pendulum's tip (length 1) in the plane: a nonlinear output map."""
    return jnp.stack([jnp.sin(x[0]), -jnp.cos(x[0])])


def test_nonlinear_output_matches_direct_minimisation():
    """y = g(x) (the tip position): Gauss-Newton on the linearised output, the same optimum as
    BFGS on J(u) with the output written here."""
    _, r, x0 = pendulum_problem()
    r_tip = np.stack([np.sin(r[:, 0]), -np.cos(r[:, 0])], -1)
    W = lqt.Weights(Q=10.0, P=0.01, S=100.0)
    sol = lqt.ilqt(PEND, W, r_tip, x0, np.zeros((N, 1)), output=tip)
    assert sol.status == I.CONVERGED
    np.testing.assert_allclose(sol.y, jax.vmap(tip)(sol.x), rtol=1e-14, atol=1e-14)

    def J(u):
        _, xs = jax.lax.scan(lambda x, u_k: (PEND(x, u_k), x), jnp.asarray(x0),
                             jnp.concatenate([u.reshape(N, 1), u[-1:, None]]))
        e = jax.vmap(tip)(xs) - r_tip
        return 0.5 * (10.0 * jnp.sum(e[:N] ** 2) + 0.01 * jnp.sum(u ** 2) + 100.0 * e[N] @ e[N])

    vg = jax.jit(jax.value_and_grad(J))
    res = scipy.optimize.minimize(lambda u: [np.asarray(a) for a in vg(u)], np.zeros(N),
                                  jac=True, method="BFGS", options=dict(gtol=1e-9, maxiter=4000))
    np.testing.assert_allclose(sol.cost, res.fun, rtol=1e-9)
    assert _rel(sol.u, res.x.reshape(N, 1)) < 1e-4


def test_batched_paths_equal_one_by_one():
    W, r, x0 = pendulum_problem()
    refs = np.stack([r, pendulum_problem(0.5)[1], pendulum_problem(3.0)[1]])
    batch = lqt.ilqt(PEND, W, refs, x0, np.zeros((N, 1)))
    np.testing.assert_array_equal(batch.status, I.CONVERGED)
    assert len(set(np.asarray(batch.iterations).tolist())) > 1  # each path its own count
    for b in range(3):
        one = lqt.ilqt(PEND, W, refs[b], x0, np.zeros((N, 1)))
        if b == 0:
            compiled = I._ilqt._cache_size()
        assert I._ilqt._cache_size() == compiled  # new values, same shapes: no recompile
        assert batch.iterations[b] == one.iterations
        for name in ("x", "u", "K", "cost"):
            np.testing.assert_allclose(getattr(batch, name)[b], getattr(one, name), rtol=1e-9,
                                       atol=1e-12, err_msg=name)
    # a NaN in one path's reference: that path is NON_FINITE, the others as before
    refs[1, 7, 0] = np.nan
    bad = lqt.ilqt(PEND, W, refs, x0, np.zeros((N, 1)))
    np.testing.assert_array_equal(bad.status, [I.CONVERGED, I.NON_FINITE, I.CONVERGED])
    assert bad.iterations[1] == 0
    np.testing.assert_array_equal(bad.u[2], batch.u[2])


def test_weights_per_path_equal_one_by_one():
    """Weights with batch axes before their per-step form, Q (3, N+1, p, p) (its last sample
    joins S) and P (3, N, 1, 1), against one solve per path with that path's weights."""
    W, r, x0 = pendulum_problem()
    q, p_ = np.array([0.5, 1.0, 4.0]), np.array([2.0, 1.0, 0.5])
    Q = q[:, None, None, None] * np.broadcast_to(W.Q, (N + 1, 2, 2))
    P = p_[:, None, None, None] * np.full((N, 1, 1), W.P)
    batch = lqt.ilqt(PEND, W._replace(Q=Q, P=P), r, x0, np.zeros((N, 1)))
    np.testing.assert_array_equal(batch.status, I.CONVERGED)
    for b in range(3):  # the shapes of pendulum_problem's weights: no new compile
        one = lqt.ilqt(PEND, lqt.Weights(q[b] * W.Q, p_[b] * W.P, W.S + Q[b, N]), r, x0,
                       np.zeros((N, 1)))
        assert batch.iterations[b] == one.iterations
        np.testing.assert_allclose(batch.u[b], one.u, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match=r"weights.P must have shape \(\.\.\., 30, 1, 1\) "
                       r"\(weights per path\), got \(2, 30, 1, 2\)"):
        lqt.ilqt(PEND, W._replace(P=np.zeros((2, N, 1, 2))), r, x0, np.zeros((N, 1)))


@pytest.mark.long
def test_under_user_jit_and_vmap():
    W, r, x0 = pendulum_problem()
    refs = np.stack([r, pendulum_problem(0.5)[1], pendulum_problem(3.0)[1]])
    batch = lqt.ilqt(PEND, W, refs, x0, np.zeros((N, 1)))
    mapped = jax.jit(jax.vmap(lambda r: lqt.ilqt(PEND, W, r, x0, jnp.zeros((N, 1)))))(refs)
    np.testing.assert_array_equal(mapped.iterations, batch.iterations)
    np.testing.assert_array_equal(mapped.status, batch.status)
    np.testing.assert_allclose(mapped.u, batch.u, rtol=1e-9, atol=1e-12)


def test_gradients_match_central_differences():
    """d/dtheta of a functional of u* and x* (not the cost: its gradient needs no du*/dtheta)."""
    W, r, x0 = pendulum_problem()
    rng = np.random.default_rng(1)
    cu, cx = rng.standard_normal((N, 1)), rng.standard_normal((N + 1, 2))

    def L(q_scale, r, x0):
        sol = lqt.ilqt(PEND, W._replace(Q=q_scale * W.Q), r, x0, jnp.zeros((N, 1)))
        return jnp.vdot(cu, sol.u) + jnp.vdot(cx, sol.x)

    g_q, g_r, g_x0 = jax.grad(L, argnums=(0, 1, 2))(1.0, r, x0)
    eps = 1e-5
    fd = (L(1 + eps, r, x0) - L(1 - eps, r, x0)) / (2 * eps)
    np.testing.assert_allclose(g_q, fd, rtol=1e-6)
    d = rng.standard_normal(r.shape)
    fd = (L(1.0, r + eps * d, x0) - L(1.0, r - eps * d, x0)) / (2 * eps)
    np.testing.assert_allclose(jnp.vdot(g_r, d), fd, rtol=1e-6)
    d0 = rng.standard_normal(2)
    fd = (L(1.0, r, x0 + eps * d0) - L(1.0, r, x0 - eps * d0)) / (2 * eps)
    np.testing.assert_allclose(jnp.vdot(g_x0, d0), fd, rtol=1e-6)


@pytest.mark.long
def test_gradient_of_a_plant_parameter():
    """A traced value the step function closes over (the mass) is differentiated implicitly."""
    W, r, x0 = pendulum_problem()

    def L(mass):
        return jnp.sum(lqt.ilqt(lqt.nonlinear.pendulum(DT, mass=mass), W, r, x0,
                                jnp.zeros((N, 1))).u ** 2)

    eps = 1e-5
    np.testing.assert_allclose(jax.grad(L)(1.2), (L(1.2 + eps) - L(1.2 - eps)) / (2 * eps),
                               rtol=1e-6)


@pytest.mark.long
def test_gauss_newton_gradient_is_first_order():
    """cg_max_iter=0 (one LQ solve at the optimum) misses the curvature of f: its gradient is
    off by more than the exact one's central-difference tolerance, less with each CG step."""
    W, r, x0 = pendulum_problem()
    cu = np.random.default_rng(2).standard_normal((N, 1))

    def L(q_scale, settings):
        return jnp.vdot(cu, lqt.ilqt(PEND, W._replace(Q=q_scale * W.Q), r, x0, jnp.zeros((N, 1)),
                                     settings=settings).u)

    eps = 1e-5
    fd = (L(1 + eps, None) - L(1 - eps, None)) / (2 * eps)
    errors = [abs(jax.grad(L)(1.0, lqt.ILQTSettings(cg_max_iter=i)) - fd) / abs(fd)
              for i in (0, 1, 50)]
    assert errors[2] < 1e-6 < errors[0] and errors[1] < errors[0]


def test_float32_stays_float32():
    W, r, x0 = pendulum_problem()
    W32 = lqt.Weights(*(np.asarray(w, np.float32) for w in W))
    sol = lqt.ilqt(PEND, W32, r.astype(np.float32), x0.astype(np.float32),
                   np.zeros((N, 1), np.float32))
    assert all(a.dtype == jnp.float32 for a in (sol.x, sol.u, sol.y, sol.K, sol.cost))
    assert sol.status == I.CONVERGED
    sol64 = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)))
    np.testing.assert_allclose(sol.cost, sol64.cost, rtol=1e-4)
    assert _rel(sol.u, np.asarray(sol64.u)) < 1e-2


def test_non_finite_dynamics_are_a_status():
    """NaN from the step (its value at x0 = -1, its Jacobian at x0 = 0) is NON_FINITE, never a
    converged NaN result."""
    W, r, x0 = lqt.Weights(1.0, 0.1), np.ones((5, 2)), np.array([[-1.0, -1.0], [0.0, 0.0]])
    sol = lqt.ilqt(lambda x, u: x + u + jnp.sqrt(x), W, r, x0, np.zeros((4, 2)))
    np.testing.assert_array_equal(sol.status, I.NON_FINITE)
    np.testing.assert_array_equal(sol.iterations, 0)
    assert np.all(np.isnan(sol.x[0, 1:])) and np.all(np.isfinite(sol.x[1]))


def test_no_descent_is_a_line_search_failure():
    """A kink the Jacobian cannot see (d|u|/du = 0 at 0 in JAX): the LQ step predicts a decrease
    that no step size gives; the path reports it and keeps u_init."""
    W, r = lqt.Weights(1.0, 0.01, 1.0), np.array([[0.0], [1.0]])
    sol = lqt.ilqt(lambda x, u: x + u - 3 * jnp.abs(u), W, r, np.zeros(1), np.zeros((1, 1)))
    assert sol.status == I.LINE_SEARCH_FAILED and sol.iterations == 0
    np.testing.assert_array_equal(sol.u, 0.0)


@pytest.mark.long
def test_levenberg_marquardt_reaches_the_same_optimum():
    W, r, x0 = pendulum_problem()
    plain = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)))
    damped = lqt.ilqt(PEND, W, r, x0, np.zeros((N, 1)),
                      settings=lqt.ILQTSettings(mu=0.01, max_iter=200))
    assert damped.status == I.CONVERGED and damped.iterations > plain.iterations
    np.testing.assert_allclose(damped.cost, plain.cost, rtol=1e-12)
    assert _rel(damped.u, np.asarray(plain.u)) < 1e-6


@pytest.mark.parametrize("case, match", [
    ("step_shape", r"step\(x, u\) must return .* shape \(2,\).* got \(3,\)"),
    ("step_tuple", r"step\(x, u\) must return .* got tuple"),
    ("u_init", r"u_init must have shape \(\.\.\., N, m\).* got \(30,\)"),
    ("reference", r"reference must have shape \(\.\.\., 31, 2\).* got \(30, 2\)"),
    ("output", r"output\(x\) must return an array of shape \(2,\).* got \(1,\)"),
    ("D", r"output must have shape \(p, 2\).* got \(2, 3\)"),
    ("P", r"weights.P must have shape"),
    ("settings", r"settings.backtrack must be in \(0, 1\), got 1.5"),
    ("batch", r"batch axes .* must broadcast"),
])
def test_bad_input_raises(case, match):
    W, r, x0 = pendulum_problem()
    args = dict(step=PEND, weights=W, reference=r, x0=x0, u_init=np.zeros((N, 1)))
    kw = {}
    if case == "step_shape":
        args["step"] = lambda x, u: jnp.concatenate([x, u])
    elif case == "step_tuple":
        args["step"] = lambda x, u: (x, u)
    elif case == "u_init":
        args["u_init"] = np.zeros(N)
    elif case == "reference":
        args["reference"] = r[:N]
    elif case == "output":
        kw["output"] = lambda x: x[:1]
    elif case == "D":
        kw["output"] = np.zeros((2, 3))
    elif case == "P":
        args["weights"] = W._replace(P=np.zeros((N + 1, 1, 1)))
    elif case == "settings":
        kw["settings"] = lqt.ILQTSettings(backtrack=1.5)
    elif case == "batch":
        args["reference"], args["x0"] = np.stack([r] * 3), np.zeros((2, 2))
    with pytest.raises(ValueError, match=match):
        lqt.ilqt(*args.values(), **kw)
