"""Box limits ``lo_k <= u_k <= hi_k`` on the inputs of :func:`lqtjax.ilqt`.

The method is control-limited DDP (Tassa, Mansard & Todorov, "Control-limited differential
dynamic programming", ICRA 2014) in the Gauss-Newton form of :mod:`lqtjax.core.ilqt_steps`.
One iteration around a rollout ``(xbar, ubar)`` with ``ubar`` in the box:

- :func:`backward_pass`: the value function ``V_k(dx) = 1/2 dx'R_k dx + h_k'dx`` of the LQ model
  of the deviations, where the feedforward of each step is a box QP in ``m`` unknowns,

      k_k = argmin 1/2 d'M_k d + q_k'd   s.t.  lo_k - ubar_k <= d <= hi_k - ubar_k,
      M_k = P_k + mu I + B_k'R_{k+1}B_k,  q_k = P_k (ubar_k - u_ref_k) + B_k'h_{k+1},

  solved by projected Newton (:func:`box_qp`). The feedback rows of the inputs at a bound (of
  ``ubar_k`` or of ``ubar_k + k_k``) are zero, the others ``K_f = -M_ff^-1 (B_k'R_{k+1}A_k)_f``;
  ``R_k`` and ``h_k`` are the model's cost-to-go of that affine policy (exact for any K; Joseph
  form for R). Without a bound active this is the Riccati pass of ``gn_step``.
- the model step ``du = k + K dx`` from ``dx_0 = 0``: its model cost is ``sum_k (k_k'q_k +
  1/2 k_k'M_k k_k) <= 0`` (each ``k_k`` beats ``d = 0``), so ``slope = grad J . du < 0`` unless
  ``k = 0``: a descent direction, and the convergence test of the unlimited iteration applies.
- :func:`line_search`: the closed loop of ``ilqt_steps.line_search`` with each input clipped into
  the box, ``u_k = clip(ubar_k + alpha k_k + K_k (x_k - xbar_k), lo_k, hi_k)``. For small alpha
  no free input is clipped (it lies strictly inside the box at alpha = 0), so ``slope`` is the
  path's derivative at alpha = 0 and Armijo's test is the unlimited one.

Every iterate is in the box exactly (``clip``; ``u_init`` is clipped first). At a fixed point
(``k = 0``) the free inputs' ``q_k`` vanish, so ``h`` is the costate of the rollout and ``q_k``
the gradient of J in ``u_k``: the KKT conditions of the limited problem. Gradients
(:func:`hessian_solve`): implicit at the optimum through its active set (strict
complementarity assumed): on the free inputs ``H_ff v_f = u_bar_f`` (conjugate gradients,
preconditioned by the LQ problem with the active inputs held), the bounds of active inputs get
``u_bar_a - (H v)_a``.

Why this method (issue 21): the ADMM of :mod:`lqtjax.constrained` shares one factorisation of
a time-invariant plant; the linearisation here varies per step and per iteration, so ADMM would
refactor every iteration and still stop at a tolerance. Box-DDP costs one backward pass with
``m``-sized box QPs per iteration, its iterates satisfy the box exactly and its fixed points are
the KKT points of the limited problem.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from lqtjax.core import ilqt_implicit as imp
from lqtjax.core import ilqt_steps as st
from lqtjax.core import tv_passes as tp
from lqtjax.core.dtypes import check_dtype
from lqtjax.core.linalg import mm, spd_solve

BOX_QP_MAX_ITER = 30  # projected-Newton iterations of one step's box QP (m of a few: 1-4)
_ALPHAS = 12  # step sizes 1, 1/2, ..., 2^-11 tried at once by the box QP's line search


class Box(NamedTuple):
    """One path's limits ``lo <= u <= hi``, each ``(N, m)`` in the solve's dtype (+-inf: none)."""

    lo: Array
    hi: Array


def check_limits(u_limits, N: int, m: int) -> tuple:
    """Trace-time check of ``u_limits = (lo, hi)``; their batch axes (values checked when
    concrete).

    Each of ``lo``, ``hi``: a scalar, ``(m,)`` per input, ``(N, m)`` per step, or
    ``(..., N, m)`` per path.

    Raises:
        TypeError: ``u_limits`` not a pair, or non-numeric.
        ValueError: a shape that does not fit; NaN; ``lo > hi`` anywhere.
    """
    if not isinstance(u_limits, tuple | list) or len(u_limits) != 2:
        raise TypeError(f"u_limits must be a pair (lo, hi) of input bounds, got "
                        f"{type(u_limits).__name__}")
    batches = []
    for name, a in zip(("u_limits[0] (lo)", "u_limits[1] (hi)"), u_limits, strict=True):
        if a is None:
            raise TypeError(f"{name} must be a number or an array, got None (-inf or inf: no "
                            "bound)")
        check_dtype(name, a)
        s = np.shape(a)
        if not (s in ((), (m,)) or (len(s) >= 2 and s[-2:] == (N, m))):
            raise ValueError(f"{name} must have shape (), ({m},) (per input), ({N}, {m}) (per "
                             f"step) or (..., {N}, {m}) (per path), got {s}")
        batches.append(s[:-2] if len(s) >= 2 else ())
    try:
        batch = np.broadcast_shapes(*batches)
    except ValueError:
        raise ValueError(f"u_limits: the batch axes of lo {batches[0]} and hi {batches[1]} "
                         "must broadcast together") from None
    lo, hi = (None if isinstance(a, jax.core.Tracer) else np.asarray(a, float) for a in u_limits)
    for name, a in (("u_limits[0] (lo)", lo), ("u_limits[1] (hi)", hi)):
        if a is not None and np.isnan(a).any():
            raise ValueError(f"{name} must not be NaN (use -inf/inf for an input without a "
                             f"bound), got NaN at index {np.argwhere(np.isnan(a))[0].tolist()}")
    if lo is not None and hi is not None:
        lo_b, hi_b = np.broadcast_arrays(lo, hi)
        if (lo_b > hi_b).any():
            bad = tuple(np.argwhere(lo_b > hi_b)[0])
            raise ValueError(f"u_limits: lo must be <= hi, got lo = {lo_b[bad]} > hi = "
                             f"{hi_b[bad]} at index {[int(i) for i in bad]}")
    return tuple(batch)


def valid(box: Box) -> Array:
    """``()`` bool: the box is not empty and has no NaN (for traced limits)."""
    return jnp.all(box.lo <= box.hi)


def clip(u: Array, box: Box) -> Array:
    return jnp.clip(u, box.lo, box.hi)


def box_qp(H: Array, q: Array, lo: Array, hi: Array) -> Array:
    """``argmin 1/2 d'H d + q'd`` s.t. ``lo <= d <= hi`` (``lo <= 0 <= hi``), ``(m,)``.

    Projected Newton (Bertsekas 1982, as Tassa et al.'s ``boxQP``): from the clipped
    unconstrained minimiser, a Newton step on the inputs not held at a bound by their gradient,
    projected, with a backtracking line search (all step sizes at once); stops when a step moves
    no entry by more than ``10 eps (1 + |d|)`` or after :data:`BOX_QP_MAX_ITER` steps. H SPD.
    """
    m = q.shape[0]
    eye = jnp.eye(m, dtype=q.dtype)
    alphas = 0.5 ** jnp.arange(_ALPHAS, dtype=q.dtype)
    tol = 10 * jnp.finfo(q.dtype).eps

    def fval(d):
        return 0.5 * jnp.sum(d * tp.mv(H, d), -1) + jnp.sum(q * d, -1)

    def body(c):
        i, d, _ = c
        grad = q + tp.mv(H, d)
        held = ((d <= lo) & (grad > 0)) | ((d >= hi) & (grad < 0))
        free = ~held
        Hf = jnp.where(free[:, None] & free[None, :], H, eye)
        step = -spd_solve(Hf, jnp.where(free, grad, 0)[:, None])[:, 0]
        trial = jnp.clip(d + alphas[:, None] * step, lo, hi)  # (alphas, m)
        ok = fval(trial) <= fval(d) + 1e-4 * jnp.sum((trial - d) * grad, -1)
        new = jnp.where(jnp.any(ok), trial[jnp.argmax(ok)], d)
        moved = jnp.max(jnp.abs(new - d)) > tol * (1 + jnp.max(jnp.abs(d)))
        return i + 1, new, moved

    d0 = jnp.clip(-spd_solve(H, q[:, None])[:, 0], lo, hi)
    return jax.lax.while_loop(lambda c: c[2] & (c[0] < BOX_QP_MAX_ITER), body,
                              (0, d0, jnp.array(True)))[1]


def backward_pass(A, B, W, w, P_mu, g_u, R_N, h_N, feed, extra) -> tuple[Array, Array]:
    """The backward pass of the module docstring: ``(K (N, m, n), k (N, m))``.

    Args:
        A: ``(N, n, n)``, B: ``(N, n, m)`` the linearisation; W: ``(N, n, n)`` state weights
            ``C'QC``, w: ``(N, n)`` linear state terms ``C'Q e``; P_mu: ``(N, m, m)`` input
            weights (with ``mu I``); g_u: ``(N, m)`` linear input terms; R_N, h_N: terminal.
        feed: ``feed(M (m, m), q (m,), extra_k) -> (k_k (m,), held (m,) bool)``, the feedforward
            and the inputs whose feedback rows are zero.
        extra: per-step data for ``feed`` (a pytree with time axis first).
    """
    m = B.shape[-1]
    eye = jnp.eye(m, dtype=B.dtype)

    def step(carry, xs):
        R1, h1 = carry
        A_k, B_k, W_k, w_k, Pm_k, gu_k, ex = xs
        BR = mm(B_k.T, R1)
        M = tp.sym(Pm_k + mm(BR, B_k))
        Qux = mm(BR, A_k)
        q = gu_k + tp.mv(B_k.T, h1)
        k, held = feed(M, q, ex)
        free = ~held
        Mf = jnp.where(free[:, None] & free[None, :], M, eye)
        K = -spd_solve(Mf, jnp.where(free[:, None], Qux, 0))
        Acl = A_k + mm(B_k, K)
        R = tp.sym(W_k + mm(mm(K.T, Pm_k), K) + mm(mm(Acl.T, R1), Acl))  # Joseph form
        h = w_k + tp.mv(A_k.T, h1) + tp.mv(K.T, tp.mv(M, k) + q) + tp.mv(Qux.T, k)
        return (R, h), (K, k)

    _, (K, k) = jax.lax.scan(step, (tp.sym(R_N), h_N), (A, B, W, w, P_mu, g_u, extra),
                             reverse=True)
    return K, k


def _model(C, prob: st.Problem):
    N = C.shape[0] - 1
    return (jnp.einsum("kpn,kpq,kqj->knj", C[:N], prob.Q, C[:N]), C[N].T @ prob.S_N @ C[N])


def box_step(g, prob: st.Problem, box: Box, x: Array, u: Array, A, B, C, mu) -> st.GNStep:
    """The limited LQ step around ``(x, u)`` (module docstring); as ``ilqt_steps.gn_step``."""
    N, n, m = B.shape
    W, R_N = _model(C, prob)
    e = st.outputs(g, prob.D, x) - prob.r
    Qe = jnp.einsum("kpq,kq->kp", prob.Q, e[:N])
    w = jnp.einsum("kpn,kp->kn", C[:N], Qe)
    Pv = jnp.einsum("kij,kj->ki", prob.P, u - prob.u_ref)
    h_N = C[N].T @ (prob.S_N @ e[N])
    lo, hi = box.lo - u, box.hi - u

    def feed(M, q, ex):
        lo_k, hi_k = ex
        d = box_qp(M, q, lo_k, hi_k)
        return d, (lo_k >= 0) | (hi_k <= 0) | (d <= lo_k) | (d >= hi_k)

    P_mu = prob.P + mu * jnp.eye(m, dtype=prob.P.dtype)
    K, k = backward_pass(A, B, W, w, P_mu, Pv, R_N, h_N, feed, (lo, hi))
    dx, du = tp.forward_pass(A, B, jnp.zeros((N, n), x.dtype), K, k, jnp.zeros((n,), x.dtype))
    Cdx = jnp.einsum("kpn,kn->kp", C, dx)
    slope = jnp.vdot(Cdx[:N], Qe) + jnp.vdot(du, Pv) + Cdx[N] @ (prob.S_N @ e[N])
    return st.GNStep(K=K, k=k, dx=dx, du=du, slope=slope)


def closed_loop(f, x0, xbar, ubar, K, k, alpha, box: Box) -> tuple[Array, Array]:
    """``u_k = clip(ubar_k + alpha k_k + K_k (x_k - xbar_k))``, ``x_{k+1} = f(x_k, u_k)``."""

    def step(x, xs):
        xb, ub, K_k, k_k, lo, hi = xs
        u = jnp.clip(ub + alpha * k_k + tp.mv(K_k, x - xb), lo, hi)
        x1 = f(x, u)
        return x1, (x1, u)

    _, (xs, u) = jax.lax.scan(step, x0, (xbar[:-1], ubar, K, k, box.lo, box.hi))
    return jnp.concatenate([x0[None], xs]), u


def line_search(f, g, prob: st.Problem, x, u, J, step: st.GNStep, armijo, backtrack,
                max_backtracks, box: Box) -> st.Trial:
    """``ilqt_steps.line_search`` on the clipped closed loop (:func:`closed_loop`)."""

    def cond(t):
        return ~t.accepted & (t.alpha > backtrack ** (max_backtracks + 0.5))

    def body(t):
        alpha = t.alpha
        xt, ut = closed_loop(f, prob.x0, x, u, step.K, step.k, alpha, box)
        Jt = st.cost(g, prob, xt, ut)
        finite = jnp.isfinite(Jt) & jnp.all(jnp.isfinite(xt)) & jnp.all(jnp.isfinite(ut))
        ok = finite & (Jt <= J + armijo * alpha * step.slope)
        return st.Trial(xt, ut, Jt, jnp.where(ok, alpha, alpha * backtrack), ok,
                        t.any_finite | finite)

    one = jnp.ones((), J.dtype)
    return jax.lax.while_loop(cond, body, st.Trial(x, u, J, one, jnp.array(False),
                                                   jnp.array(False)))


def _held_inverse(f, g, prob: st.Problem, u: Array, free: Array):
    """``b -> du``: the minimiser of ``1/2 du'H_GN du - b'du`` with ``du = 0`` where not
    ``free`` (one LQ solve with those inputs held: the preconditioner of :func:`hessian_solve`)."""
    f = st.bind(f, prob)
    x = st.rollout(f, prob.x0, u)
    A, B, C = st.linearise(f, g, prob.D, x, u)
    W, R_N = _model(C, prob)
    N, n, m = B.shape
    eye = jnp.eye(m, dtype=u.dtype)
    zero_c, zero_n = jnp.zeros((N, n), u.dtype), jnp.zeros((n,), u.dtype)

    def feed(M, q, fr):
        Mf = jnp.where(fr[:, None] & fr[None, :], M, eye)
        return -spd_solve(Mf, jnp.where(fr, q, 0)[:, None])[:, 0], ~fr

    def apply(b):
        K, k = backward_pass(A, B, W, zero_c, prob.P, -b, R_N, zero_n, feed, free)
        return tp.forward_pass(A, B, zero_c, K, k, zero_n)[1]

    return apply


def hessian_solve(f, g, prob: st.Problem, u: Array, b: Array, free: Array, max_iter: int,
                  rtol) -> tuple[Array, Array]:
    """``v (N, m)`` with ``H_ff v_f = b_f``, ``v = 0`` off ``free``, and ``H v``.

    As ``ilqt_implicit.hessian_solve`` (preconditioned CG, from the preconditioner's answer) on
    the free inputs, preconditioned by :func:`_held_inverse`.
    """
    mask = free.astype(u.dtype)
    precond = _held_inverse(f, g, prob, u, free)
    hvp = imp.hvp_of(f, g, prob, u)
    v = imp.pcg(lambda v: mask * hvp(v), precond, mask * b, max_iter, rtol)
    return v, hvp(v)


def box_cotangent(box: Box, u: Array, u_bar: Array, Hv: Array) -> Box:
    """The limits' cotangent: ``u_bar - (H v)`` on the inputs held at that bound, else 0."""
    g = u_bar - Hv
    return Box(jnp.where(u <= box.lo, g, 0), jnp.where((u >= box.hi) & (u > box.lo), g, 0))
