"""The pieces of one iteration of :func:`lqtjax.ilqt`, for one path (no batch axes).

The nonlinear problem (:mod:`lqtjax.core.ilqt`) for k = 0..N-1, with ``y_k = g(x_k)`` (``D x_k``
for a linear output):

    x_{k+1} = f(x_k, u_k),    J(u) = 1/2 sum_{k<N} (e_k'Q_k e_k + v_k'P_k v_k) + 1/2 e_N'S_N e_N,
    e_k = g(x_k) - r_k,       v_k = u_k - u_ref_k.

One Gauss-Newton step around a rollout ``(xbar, ubar)`` (``xbar_{k+1} = f(xbar_k, ubar_k)``):

- :func:`linearise`: ``A_k = df/dx``, ``B_k = df/du`` at ``(xbar_k, ubar_k)`` (``jax.jacfwd``,
  ``vmap``-ed over time) and ``C_k = dg/dx`` at ``xbar_k``.
- :func:`gn_step`: the time-varying LQT of the deviations ``dx_{k+1} = A_k dx_k + B_k du_k``,
  ``dx_0 = 0`` (no affine term: ``xbar`` is a rollout of f, so ``c_k = f(xbar_k, ubar_k) -
  xbar_{k+1} = 0``), with the cost expanded to second order in ``(dx, du)`` without the
  curvature of f and g (Gauss-Newton): outputs ``C_k dx_k`` tracking ``-e_k``, controls ``du_k``
  tracking ``u_ref_k - ubar_k``, and Levenberg-Marquardt ``mu I`` added to ``P_k`` in the
  Riccati pass only (a proximal term ``mu/2 |du|^2``, not a change of the cost). The passes are
  those of :func:`lqtjax.solve_tv` (:mod:`lqtjax.core.tv_passes`). It returns the feedback
  ``K_k``, the feedforward ``k_k``, the model's step ``(dx, du)`` and the slope
  ``dJ = grad J(ubar) . du`` (< 0: a descent direction), the directional derivative that the
  Armijo test uses.
- :func:`line_search`: Armijo backtracking on the true cost along the closed-loop rollout
  ``u_k = ubar_k + alpha k_k + K_k (x_k - xbar_k)``, ``x_{k+1} = f(x_k, u_k)`` (as iLQR does;
  for alpha = 1 and a linear f it is the LQ optimum). Its slope at alpha = 0 is ``dJ`` exactly
  (the closed loop's first-order deviations are ``alpha (dx, du)``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax.core import tv_passes as tp


class Problem(NamedTuple):
    """One path's data in the solve's dtype (no batch axes).

    Attributes:
        Q: ``(N, p, p)`` output weights Q_0..Q_{N-1}.
        P: ``(N, m, m)`` control weights.
        S_N: ``(p, p)`` terminal weight (S, plus Q_N when Q has N+1 entries).
        r: ``(N+1, p)`` reference.
        u_ref: ``(N, m)`` control reference.
        x0: ``(n,)`` initial state.
        D: ``(p, n)`` linear output matrix, or ``None`` when an output function is given.
        params: the arrays that the step function closes over (``jax.closure_convert``): the
            step is ``f(x, u, *params)`` (:func:`bind`), so that they are differentiated too.
    """

    Q: Array
    P: Array
    S_N: Array
    r: Array
    u_ref: Array
    x0: Array
    D: Array | None
    params: tuple = ()


def bind(f, prob: Problem):
    """The step ``(x, u) -> f(x, u, *prob.params)`` of a closure-converted ``f``."""
    return lambda x, u: f(x, u, *prob.params)


class GNStep(NamedTuple):
    """The LQ step of one iteration: ``du_k = K_k dx_k + k_k`` and its model trajectory.

    Attributes:
        K: ``(N, m, n)`` feedback gains.  k: ``(N, m)`` feedforward.
        dx: ``(N+1, n)``, du: ``(N, m)`` the LQ model's step at alpha = 1.
        slope: ``()`` ``grad J(ubar) . du`` (the cost's derivative along the step).
    """

    K: Array
    k: Array
    dx: Array
    du: Array
    slope: Array


class State(NamedTuple):
    """The iteration's state: of one path (``x (N+1, n)``, ``u (N, m)``, ``K (N, m, n)``,
    scalar ``J``, ``iterations``, ``status``, ``done``), or of L paths with the lanes last
    (:mod:`lqtjax.core.ilqt_batch`: those scalars ``(L,)``)."""

    x: Array
    u: Array
    J: Array
    K: Array
    iterations: Array
    status: Array
    done: Array


def rollout(f, x0: Array, u: Array) -> Array:
    """Open-loop rollout ``x_{k+1} = f(x_k, u_k)``: ``x (N+1, n)`` from ``x0 (n,)``, ``u (N, m)``.
    """

    def step(x, u_k):
        x1 = f(x, u_k)
        return x1, x1

    _, xs = jax.lax.scan(step, x0, u)
    return jnp.concatenate([x0[None], xs])


def closed_loop(f, x0, xbar, ubar, K, k, alpha) -> tuple[Array, Array]:
    """``u_k = ubar_k + alpha k_k + K_k (x_k - xbar_k)``, ``x_{k+1} = f(x_k, u_k)``: ``(x, u)``."""

    def step(x, xs):
        xb, ub, K_k, k_k = xs
        u = ub + alpha * k_k + tp.mv(K_k, x - xb)
        x1 = f(x, u)
        return x1, (x1, u)

    _, (xs, u) = jax.lax.scan(step, x0, (xbar[:-1], ubar, K, k))
    return jnp.concatenate([x0[None], xs]), u


def outputs(g, D, x: Array) -> Array:
    """``y (N+1, p)``: ``D x_k``, or ``g(x_k)`` when ``g`` is given."""
    return x @ D.T if g is None else jax.vmap(g)(x)


def cost(g, prob: Problem, x: Array, u: Array) -> Array:
    """The true cost J of a trajectory ``x (N+1, n)``, ``u (N, m)`` (module docstring)."""
    e = outputs(g, prob.D, x) - prob.r
    v = u - prob.u_ref
    running = (jnp.einsum("ki,kij,kj->", e[:-1], prob.Q, e[:-1])
               + jnp.einsum("ki,kij,kj->", v, prob.P, v))
    return 0.5 * (running + e[-1] @ prob.S_N @ e[-1])


def reduced_cost(f, g, prob: Problem, u: Array) -> Array:
    """``J(u)`` of the rollout of ``u`` from ``prob.x0`` (``f`` closure-converted)."""
    return cost(g, prob, rollout(bind(f, prob), prob.x0, u), u)


def linearise(f, g, D, x: Array, u: Array) -> tuple[Array, Array, Array]:
    """``A (N, n, n)``, ``B (N, n, m)`` of f along ``(x[:N], u)``; ``C (N+1, p, n)`` of g
    along x."""
    A, B = jax.vmap(jax.jacfwd(f, argnums=(0, 1)))(x[:-1], u)
    C = jnp.broadcast_to(D, (x.shape[0], *D.shape)) if g is None else jax.vmap(jax.jacfwd(g))(x)
    return A, B, C


def gn_gains(A, B, C, prob: Problem, mu) -> tp.TVGains:
    """The Riccati pass of the Gauss-Newton model (``P_k + mu I`` as the control weight)."""
    N, m = B.shape[0], B.shape[-1]
    W = jnp.einsum("kpn,kpq,kqj->knj", C[:N], prob.Q, C[:N])  # C_k' Q_k C_k
    P_mu = prob.P + mu * jnp.eye(m, dtype=prob.P.dtype)
    return tp.riccati_pass(A, B, W, P_mu, C[N].T @ prob.S_N @ C[N])


def gn_step(g, prob: Problem, x: Array, u: Array, A, B, C, mu) -> GNStep:
    """The LQ step around ``(x, u)`` (module docstring); ``A, B, C`` from :func:`linearise`."""
    N, n = A.shape[0], A.shape[-1]
    gains = gn_gains(A, B, C, prob, mu)
    e = outputs(g, prob.D, x) - prob.r
    Qe = jnp.einsum("kpq,kq->kp", prob.Q, e[:N])
    w = jnp.einsum("kpn,kp->kn", C[:N], Qe)  # -C_k'Q_k r'_k for the deviations' r' = -e
    h_N = C[N].T @ (prob.S_N @ e[N])
    zero_c = jnp.zeros((N, n), x.dtype)
    _, k = tp.affine_pass(A, B, zero_c, w, prob.P, prob.u_ref - u, gains, h_N)
    dx, du = tp.forward_pass(A, B, zero_c, gains.K, k, jnp.zeros((n,), x.dtype))
    Cdx = jnp.einsum("kpn,kn->kp", C, dx)
    Pv = jnp.einsum("kij,kj->ki", prob.P, u - prob.u_ref)
    slope = jnp.vdot(Cdx[:N], Qe) + jnp.vdot(du, Pv) + Cdx[N] @ (prob.S_N @ e[N])
    return GNStep(K=gains.K, k=k, dx=dx, du=du, slope=slope)


class Trial(NamedTuple):
    """The line search's result: the accepted trajectory (or the last one tried)."""

    x: Array
    u: Array
    J: Array
    alpha: Array
    accepted: Array  # () bool
    any_finite: Array  # () bool: some trial had a finite cost


def line_search(f, g, prob: Problem, x, u, J, step: GNStep, armijo, backtrack,
                max_backtracks) -> Trial:
    """Armijo backtracking: the first ``alpha = backtrack^j``, j = 0..max_backtracks, with
    ``J(alpha) <= J + armijo alpha slope`` on the closed-loop rollout (finite)."""

    def cond(t):
        return ~t.accepted & (t.alpha > backtrack ** (max_backtracks + 0.5))

    def body(t):
        alpha = t.alpha
        xt, ut = closed_loop(f, prob.x0, x, u, step.K, step.k, alpha)
        Jt = cost(g, prob, xt, ut)
        finite = jnp.isfinite(Jt) & jnp.all(jnp.isfinite(xt)) & jnp.all(jnp.isfinite(ut))
        ok = finite & (Jt <= J + armijo * alpha * step.slope)
        return Trial(xt, ut, Jt, jnp.where(ok, alpha, alpha * backtrack), ok,
                     t.any_finite | finite)

    one = jnp.ones((), J.dtype)
    return jax.lax.while_loop(cond, body, Trial(x, u, J, one, jnp.array(False),
                                                jnp.array(False)))
