"""The batched iteration of :func:`lqtjax.ilqt`: B paths at once with the batch last ("lanes").

The same iteration as the per-path one (:mod:`lqtjax.core.ilqt`, :mod:`lqtjax.core.ilqt_steps`:
linearise, LQ step, Armijo line search, the same tests and statuses), written for a batch whose
paths are the *last* axis of every per-path array: ``x (N+1, n, L)``, ``u (N, m, L)``,
``A (N, n, n, L)``, ``K (N, m, n, L)``, ``J (L,)``. An array shared by every path (a weight
given once, the output matrix D) keeps a lane axis of size 1 and broadcasts. The step function
``f(x (n,), u (m,))`` is applied to lanes by ``vmap`` over the last axis (so an elementwise
step becomes elementwise over ``(n, L)``), its Jacobians by ``jax.jacfwd`` ``vmap``-ed over
time and lanes, and the LQ passes are those of :mod:`lqtjax.core.tv_passes` in the
:data:`~lqtjax.core.tv_passes.LANES` layout. Under ``vmap`` of the per-path iteration the
batch is the leading axis, and every small n x n product of a scan step runs over axes of
length n with a stride of n^2 between paths; here each is a product of contiguous L-vectors,
which XLA:CPU vectorises. Measured on the shared 2-core CPU (2-link arm, n = 4, m = 2, N = 60,
B = 256, float64, medians of 7, one run): the LQ step (Riccati, affine and forward passes, the
slope) 77 ms under ``vmap``, 19 ms in lanes; the linearisation 46 and 41 ms (``jax.jacfwd`` of
the RK4 step, dominated by its sin/cos in either layout). Whole solves:
experiments/README.md (``ilqt_vs_trajax.py --vmap-rows``).

The loop: one ``lax.while_loop`` over iterations while any path is active (not done and under
``max_iter``); a path that is not active keeps its state (as the frozen paths of ``vmap``-ed
``while_loop``), and takes no part in the line search, which runs while any path that searches
has neither accepted a step nor reached the smallest step size. Each path's numbers are those of
the per-path iteration (to rounding: the same operations, summed in another order).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax.core import ilqt_steps as st
from lqtjax.core import tv_passes as tp

CONVERGED, MAX_ITER, LINE_SEARCH_FAILED, NON_FINITE = 0, 1, 2, 3  # as lqtjax.core.ilqt's

mm, mv, T = tp.lane_mm, tp.lane_mv, tp.lane_T


State = st.State  # of L paths, lanes last: J, iterations, status, done are (L,)


def to_lanes(a: Array, axis) -> Array:
    """A batch-first array ``(L, ...)`` (``axis`` 0) to ``(..., L)``; a shared one (``axis``
    ``None``) to ``(..., 1)``."""
    return a[..., None] if axis is None else jnp.moveaxis(a, 0, -1)


def from_lanes(a: Array) -> Array:
    """``(..., L) -> (L, ...)``."""
    return jnp.moveaxis(a, -1, 0)


def lanes_problem(prob: st.Problem, axes: st.Problem, L: int) -> st.Problem:
    """A batch-first :class:`~lqtjax.core.ilqt_steps.Problem` (its batched arrays ``(L, ...)``
    along ``axes``) in lanes; ``x0`` broadcast to L lanes (the rollouts' carry)."""
    fields = {k: to_lanes(getattr(prob, k), getattr(axes, k))
              for k in ("Q", "P", "S_N", "r", "u_ref", "x0")}
    fields["x0"] = jnp.broadcast_to(fields["x0"], (*fields["x0"].shape[:-1], L))
    return prob._replace(**fields)


def lane_fn(f):
    """``f(x (n,), u (m,))`` applied to lanes: ``(x (n, L), u (m, L)) -> (n, L)``."""
    return jax.vmap(f, in_axes=(-1, -1), out_axes=-1)


def _per_lane(reduce, a: Array) -> Array:
    """``reduce`` over every axis but the last (lanes)."""
    return reduce(a, axis=tuple(range(a.ndim - 1)))


def finite(*arrays) -> Array:
    """``(L,)``: every entry of each array's lane is finite (a lane axis of 1 broadcasts)."""
    return functools.reduce(jnp.logical_and, [_per_lane(jnp.all, jnp.isfinite(a))
                                              for a in arrays])


# Open-loop rollout of lanes, ``x (N+1, n, L)`` from ``x0 (n, L)``, ``u (N, m, L)``: the
# per-path scan of ilqt_steps, which does not look at the trailing axes
rollout = st.rollout


def closed_loop(fl, x0, xbar, ubar, K, k, alpha) -> tuple[Array, Array]:
    """``u_k = ubar_k + alpha k_k + K_k (x_k - xbar_k)``, ``x_{k+1} = f(x_k, u_k)`` of lanes,
    ``alpha (L,)``: ``(x (N+1, n, L), u (N, m, L))``."""

    def step(x, xs):
        xb, ub, K_k, k_k = xs
        u = ub + alpha * k_k + mv(K_k, x - xb)
        x1 = fl(x, u)
        return x1, (x1, u)

    _, (xs, u) = jax.lax.scan(step, x0, (xbar[:-1], ubar, K, k))
    return jnp.concatenate([x0[None], xs]), u


def outputs(g, D, x: Array) -> Array:
    """``y (K, p, L)`` of ``x (K, n, L)``: ``D x_k`` or ``g(x_k)``."""
    if g is None:
        return mv(D[None, :, :, None], x)
    return jax.vmap(jax.vmap(g, in_axes=-1, out_axes=-1))(x)


def cost(g, prob: st.Problem, x: Array, u: Array) -> Array:
    """The true cost ``J (L,)`` of lanes ``x (N+1, n, L)``, ``u (N, m, L)``."""
    e = outputs(g, prob.D, x) - prob.r
    v = u - prob.u_ref
    running = (_per_lane(jnp.sum, e[:-1] * mv(prob.Q, e[:-1]))
               + _per_lane(jnp.sum, v * mv(prob.P, v)))
    return 0.5 * (running + jnp.sum(e[-1] * mv(prob.S_N, e[-1]), axis=0))


def linearise(f, g, D, x: Array, u: Array) -> tuple[Array, Array, Array]:
    """``A (N, n, n, L)``, ``B (N, n, m, L)`` of f along lanes ``(x[:N], u)``; ``C`` of g,
    ``(N+1, p, n, L)``, or D as ``(1, p, n, 1)``."""
    jac = jax.vmap(jax.vmap(jax.jacfwd(f, argnums=(0, 1)), in_axes=-1, out_axes=-1))
    A, B = jac(x[:-1], u)
    if g is None:
        return A, B, D[None, :, :, None]
    return A, B, jax.vmap(jax.vmap(jax.jacfwd(g), in_axes=-1, out_axes=-1))(x)


def gn_step(g, prob: st.Problem, x: Array, u: Array, A, B, C, mu) -> st.GNStep:
    """The LQ step of lanes (:func:`lqtjax.core.ilqt_steps.gn_step`, every array lanes last,
    ``slope (L,)``)."""
    N, n, m = A.shape[0], A.shape[1], B.shape[2]
    C_run, C_N = (C, C[0]) if C.shape[0] == 1 else (C[:N], C[N])
    W = mm(mm(T(C_run), prob.Q), C_run)  # C_k' Q_k C_k
    P_mu = prob.P + mu * jnp.eye(m, dtype=prob.P.dtype)[:, :, None]
    gains = tp.riccati_pass(A, B, W, P_mu, mm(mm(T(C_N), prob.S_N), C_N), tp.LANES)
    e = outputs(g, prob.D, x) - prob.r
    Qe = mv(prob.Q, e[:N])
    w = mv(T(C_run), Qe)  # -C_k'Q_k r'_k for the deviations' r' = -e
    SeN = mv(prob.S_N, e[N])
    h_N = mv(T(C_N), SeN)
    _, k = tp.affine_pass(A, B, None, w, prob.P, prob.u_ref - u, gains, h_N, tp.LANES)
    dx, du = tp.forward_pass(A, B, None, gains.K, k, jnp.zeros((n, A.shape[-1]), x.dtype),
                             tp.LANES)
    Cdx = mv(C, dx)
    Pv = mv(prob.P, u - prob.u_ref)
    slope = (_per_lane(jnp.sum, Cdx[:N] * Qe) + _per_lane(jnp.sum, du * Pv)
             + jnp.sum(Cdx[N] * SeN, axis=0))
    return st.GNStep(K=gains.K, k=k, dx=dx, du=du, slope=slope)


class Trial(NamedTuple):
    """The line search of lanes: the accepted trajectories, and per path ``(L,)`` flags."""

    x: Array
    u: Array
    J: Array
    alpha: Array
    accepted: Array
    any_finite: Array
    pending: Array  # still searching


def line_search(fl, g, prob, x, u, J, step: st.GNStep, search, armijo, backtrack,
                max_backtracks) -> Trial:
    """Armijo backtracking of each path with ``search`` (:func:`~.ilqt_steps.line_search`);
    one closed-loop rollout of every lane per trial, kept where the path still searches."""
    floor = backtrack ** (max_backtracks + 0.5)

    def body(t):
        xt, ut = closed_loop(fl, prob.x0, x, u, step.K, step.k, t.alpha)
        Jt = cost(g, prob, xt, ut)
        fin = jnp.isfinite(Jt) & finite(xt, ut)
        ok = t.pending & fin & (Jt <= J + armijo * t.alpha * step.slope)
        alpha = jnp.where(t.pending & ~ok, t.alpha * backtrack, t.alpha)
        return Trial(jnp.where(ok, xt, t.x), jnp.where(ok, ut, t.u), jnp.where(ok, Jt, t.J),
                     alpha, t.accepted | ok, t.any_finite | (t.pending & fin),
                     t.pending & ~ok & (alpha > floor))

    no = jnp.zeros(J.shape, bool)
    return jax.lax.while_loop(lambda t: jnp.any(t.pending), body,
                              Trial(x, u, J, jnp.ones_like(J), no, ~search, search))


def _iteration(f, fl, g, settings, rtol, step_tol, prob, s: State, active) -> State:
    """One iteration of every active lane (``ilqt._iteration``'s tests, lane by lane)."""
    A, B, C = linearise(f, g, prob.D, s.x, s.u)
    step = gn_step(g, prob, s.x, s.u, A, B, C, settings.mu)
    lq_ok = finite(A, B, C, step.K, step.k, step.du, step.slope)
    small = -step.slope <= rtol * jnp.abs(s.J)
    search = lq_ok & ~small
    t = line_search(fl, g, prob, s.x, s.u, s.J, step, search & active, settings.armijo,
                    settings.backtrack, settings.max_backtracks)
    accepted = search & t.accepted
    moved = (_per_lane(jnp.max, jnp.abs(t.u - s.u))
             <= step_tol * (1 + _per_lane(jnp.max, jnp.abs(s.u))))
    converged = small | (accepted & ((s.J - t.J <= rtol * jnp.abs(s.J)) | moved))
    status = jnp.select([~lq_ok, converged, search & ~t.accepted & t.any_finite,
                         search & ~t.accepted], [NON_FINITE, CONVERGED, LINE_SEARCH_FAILED,
                                                 NON_FINITE], s.status)
    new = State(x=jnp.where(accepted, t.x, s.x), u=jnp.where(accepted, t.u, s.u),
                J=jnp.where(accepted, t.J, s.J), K=step.K,
                iterations=s.iterations + accepted.astype(jnp.int32),
                status=status.astype(jnp.int32), done=~lq_ok | converged | (search & ~accepted))
    return jax.tree.map(lambda a, b: jnp.where(active, a, b), new, s)


def iterate(f, g, settings, rtol, step_tol, prob: st.Problem, u_init: Array) -> State:
    """The iteration of L paths in lanes from ``u_init (N, m, L)`` (``prob`` from
    :func:`lanes_problem`, ``f`` closure-converted); ``settings`` an ``ILQTSettings``."""
    f = st.bind(f, prob)
    fl = lane_fn(f)
    x = rollout(fl, prob.x0, u_init)
    J = cost(g, prob, x, u_init)
    ok = finite(x) & jnp.isfinite(J)
    (N, m, L), n = u_init.shape, x.shape[1]
    s = State(x, u_init, J, jnp.zeros((N, m, n, L), J.dtype), jnp.zeros((L,), jnp.int32),
              jnp.where(ok, MAX_ITER, NON_FINITE).astype(jnp.int32), ~ok)

    def active(s):
        return ~s.done & (s.iterations < settings.max_iter)

    return jax.lax.while_loop(
        lambda s: jnp.any(active(s)),
        lambda s: _iteration(f, fl, g, settings, rtol, step_tol, prob, s, active(s)), s)


def trajectory(f, g, prob: st.Problem, u: Array) -> tuple[Array, Array, Array]:
    """``(x (N+1, n, L), y (N+1, p, L), J (L,))`` of lanes ``u (N, m, L)`` (differentiable)."""
    x = rollout(lane_fn(st.bind(f, prob)), prob.x0, u)
    return x, outputs(g, prob.D, x), cost(g, prob, x, u)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3, 4, 5, 6))
def optimum(f, g, settings, rtol, step_tol, axes, path_bwd, prob, u_init):
    """``u* (L, N, m)`` and ``(K, iterations, status)`` of a batch-first batch (``prob``'s
    arrays ``(L, ...)`` along ``axes``, ``u_init (L, N, m)``), iterated in lanes. Its reverse
    mode is ``path_bwd(prob, u*, u_bar)`` (one path's cotangent of ``prob``, ``ilqt``'s
    implicit gradient) ``vmap``-ed over the paths; the cotangent of an array shared by the
    paths (``axes`` ``None``) is summed over them."""
    s = iterate(f, g, settings, rtol, step_tol, lanes_problem(prob, axes, u_init.shape[0]),
                to_lanes(u_init, 0))
    return from_lanes(s.u), (from_lanes(s.K), s.iterations, s.status)


def _optimum_fwd(f, g, settings, rtol, step_tol, axes, path_bwd, prob, u_init):
    out = optimum(f, g, settings, rtol, step_tol, axes, path_bwd, prob, u_init)
    return out, (prob, out[0])


def _optimum_bwd(f, g, settings, rtol, step_tol, axes, path_bwd, res, cotangents):
    prob, u = res
    theta = jax.vmap(path_bwd, in_axes=(axes, 0, 0))(prob, u, cotangents[0])
    summed = {k: jax.tree.map(lambda a: jnp.sum(a, axis=0), getattr(theta, k))
              for k in theta._fields if getattr(axes, k) is None}
    return theta._replace(**summed), jnp.zeros_like(u)


optimum.defvjp(_optimum_fwd, _optimum_bwd)
