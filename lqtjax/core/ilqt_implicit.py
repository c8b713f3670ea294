"""The implicit gradient of :func:`lqtjax.ilqt`'s optimum ``u*(theta)``.

At a local minimum ``grad_u J(u*, theta) = 0``; differentiating that identity (the implicit
function theorem) gives ``du*/dtheta = -H^-1 d(grad_u J)/dtheta`` with ``H = d^2 J / du^2`` the
Hessian of the reduced cost ``J(u) = J(rollout(f, x0, u), u)``, curvature of f and g included.
So the reverse mode of ``u*`` is: solve ``H v = u_bar``, then ``theta_bar = -(d/dtheta)
(grad_u J(u*, theta) . v)`` (one ``jax.vjp``). Nothing is differentiated through the iterations
(:func:`jax.custom_vjp` in :mod:`lqtjax.core.ilqt`); ``theta`` is every array of the problem:
the weights, the reference, ``u_ref``, ``x0`` and the traced values that the step function
closes over (``Problem.params``: a plant parameter under the caller's ``jax.grad``).

``H v = u_bar`` is solved by conjugate gradients on Hessian-vector products (forward over
reverse through the rollout), preconditioned by the Gauss-Newton Hessian ``H_GN`` at ``u*``
(the Hessian of the last LQ problem of the iteration, which drops the curvature of f and g):
applying ``H_GN^-1`` is one LQ solve with the Riccati pass factorised once. The iteration
starts from ``v_0 = H_GN^-1 u_bar``, the gradient of "one differentiable LQ step at the optimum";
with ``cg_max_iter = 0`` that is the answer (first order in the residuals: exact when the
outputs track the reference exactly, else off by ``H_GN^-1 (H - H_GN)``), and each CG step
removes part of that error (tests/core/test_ilqt.py checks it against central differences).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax.core import ilqt_steps as st
from lqtjax.core import tv_passes as tp


def _gn_inverse(f, g, prob: st.Problem, u: Array):
    """``b -> H_GN^-1 b`` at ``u`` (the minimiser of ``1/2 du'H_GN du - b'du``, one LQ solve)."""
    f = st.bind(f, prob)
    x = st.rollout(f, prob.x0, u)
    A, B, C = st.linearise(f, g, prob.D, x, u)
    gains = st.gn_gains(A, B, C, prob, 0.0)
    N, n, m = B.shape
    zero_n, zero_c = jnp.zeros((n,), u.dtype), jnp.zeros((N, n), u.dtype)
    eye = jnp.broadcast_to(jnp.eye(m, dtype=u.dtype), (N, m, m))  # linear term -I b_k

    def apply(b):
        _, k = tp.affine_pass(A, B, zero_c, zero_c, eye, b, gains, zero_n)
        return tp.forward_pass(A, B, zero_c, gains.K, k, zero_n)[1]

    return apply


def hessian_solve(f, g, prob: st.Problem, u: Array, b: Array, max_iter: int, rtol) -> Array:
    """``v (N, m)`` with ``H v = b`` (preconditioned CG from ``H_GN^-1 b``, module docstring).

    Stops when ``|b - H v| <= rtol |b|``, after ``max_iter`` steps, or on a direction of
    nonpositive curvature (H not positive definite: not a strict minimum).
    """
    precond = _gn_inverse(f, g, prob, u)
    return pcg(hvp_of(f, g, prob, u), precond, b, max_iter, rtol)


def hvp_of(f, g, prob: st.Problem, u: Array):
    """``v -> H v``, the exact Hessian of the reduced cost at ``u`` (forward over reverse)."""
    grad = jax.grad(lambda u: st.reduced_cost(f, g, prob, u))

    def hvp(v):
        return jax.jvp(grad, (u,), (v,))[1]

    return hvp


def pcg(hvp, precond, b: Array, max_iter: int, rtol) -> Array:
    """Preconditioned conjugate gradients for ``hvp(v) = b`` from ``precond(b)``: stops when
    ``|b - hvp(v)| <= rtol |b|``, after ``max_iter`` steps, or on a direction of nonpositive
    curvature."""
    v = precond(b)
    r = b - hvp(v)
    z = precond(r)
    tol2 = (rtol * jnp.linalg.norm(b)) ** 2

    def cond(c):
        i, _, r, _, _, ok = c
        return ok & (i < max_iter) & (jnp.vdot(r, r) > tol2)

    def body(c):
        i, v, r, z, p, _ = c
        Hp = hvp(p)
        pHp, rz = jnp.vdot(p, Hp), jnp.vdot(r, z)
        ok = pHp > 0
        a = jnp.where(ok, rz / jnp.where(ok, pHp, 1), 0)
        v, r = v + a * p, r - a * Hp
        z = precond(r)
        p = z + (jnp.vdot(r, z) / jnp.where(rz == 0, 1, rz)) * p
        return i + 1, v, r, z, p, ok

    return jax.lax.while_loop(cond, body, (0, v, r, z, z, jnp.array(True)))[1]


def theta_cotangent(f, g, prob: st.Problem, u: Array, v: Array) -> st.Problem:
    """``-(d/dtheta) (grad_u J(u, theta) . v)`` for every array of ``prob``."""

    def grad_u(p):
        return jax.grad(lambda u: st.reduced_cost(f, g, p, u))(u)

    _, vjp = jax.vjp(grad_u, prob)
    return vjp(-v)[0]
