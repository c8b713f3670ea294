"""``lqt.ilqt``: iterative LQT (Gauss-Newton) on a nonlinear step ``x_{k+1} = f(x_k, u_k)``.

The problem, for k = 0..N-1 (the cost of :func:`lqtjax.solve_tv`, the dynamics any JAX function):

    x_{k+1} = f(x_k, u_k),    y_k = D x_k  (or y_k = g(x_k), a user output function),
    J(u) = 1/2 sum_{k<N} (e_k'Q_k e_k + v_k'P_k v_k) + 1/2 e_N'S_N e_N,
    e_k = y_k - r_k,          v_k = u_k - u_ref_k.

Each iteration (:mod:`lqtjax.core.ilqt_steps`): linearise f and g along the current rollout
(``jax.jacfwd`` ``vmap``-ed over time), solve the time-varying LQT of the deviations (the passes
of ``solve_tv``, with Levenberg-Marquardt ``mu I`` on the input Hessian), then an Armijo
backtracking line search on the true cost along the closed-loop rollout
``u_k = ubar_k + alpha k_k + K_k (x_k - xbar_k)``. It stops (``status``):

- ``CONVERGED`` (0): the LQ step's expected decrease ``-grad J . du`` is at most ``rtol J`` (no
  step taken), or an accepted step lowered J by at most ``rtol J``, or moved u by at most
  ``step_tol (1 + max|u|)``;
- ``MAX_ITER`` (1): ``max_iter`` accepted steps without converging;
- ``LINE_SEARCH_FAILED`` (2): no step size down to ``backtrack^max_backtracks`` gave the Armijo
  decrease (the result is the last accepted iterate);
- ``NON_FINITE`` (3): the initial rollout's cost, a linearisation or an LQ step was NaN/inf, or
  every trial of a line search was (the result is the last finite iterate, or the initial
  rollout when that was not finite);
- ``LIMITS_INVALID`` (4): ``u_limits`` empty (``lo > hi``) or NaN somewhere, when traced (a
  concrete one raises ``ValueError``); the path is not iterated.

With ``u_limits = (lo, hi)`` each LQ step is control-limited (:mod:`lqtjax.core.ilqt_limits`:
box QPs per step in the backward pass, the line search's closed loop clipped into the box); the
statuses above then describe the limited problem's iteration, and every iterate is in the box.

``iterations`` counts accepted steps: a plant that is linear converges in 1 (the step is the LQ
optimum; the next linearisation finds no decrease to make), in a few with limits active. The
loop is a ``lax.while_loop``. Without ``u_limits`` the paths of a batch iterate together with
the batch as the last axis of every array (:mod:`lqtjax.core.ilqt_batch`: the numbers of the
per-path loop ``vmap``-ed, faster on a CPU); with limits the per-path loop is ``vmap``-ed. Each
path has its own iteration count and status (the batch runs until its slowest path is done; a
finished path's state is frozen).

Gradients: ``u*`` is differentiated implicitly at the optimum (:mod:`lqtjax.core.ilqt_implicit`:
conjugate gradients on the exact Hessian, preconditioned by the last LQ problem), not through
the iterations; ``x``, ``y`` and ``cost`` follow from ``u*`` by a differentiable rollout. The
gradient is that of a converged optimum: it means little on a path whose status is not 0.
Traced values that ``f`` closes over (a plant parameter under the caller's ``jax.grad``) are
hoisted by ``jax.closure_convert`` and differentiated the same way.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core import ilqt_batch as bt
from lqtjax.core import ilqt_checks as ck
from lqtjax.core import ilqt_implicit as imp
from lqtjax.core import ilqt_limits as lim
from lqtjax.core import ilqt_steps as st
from lqtjax.core import tv
from lqtjax.core import validation as V
from lqtjax.core.weights import Weights, weight_matrix

CONVERGED, MAX_ITER, LINE_SEARCH_FAILED, NON_FINITE, LIMITS_INVALID = 0, 1, 2, 3, 4
STATUS_NAMES = {CONVERGED: "converged", MAX_ITER: "max_iter",
                LINE_SEARCH_FAILED: "line search failed", NON_FINITE: "non-finite",
                LIMITS_INVALID: "u_limits empty or NaN"}


class ILQTSettings(NamedTuple):
    """Settings of :func:`ilqt` (static: a new value compiles anew).

    Attributes:
        max_iter: most accepted steps per path.
        rtol: relative cost decrease (and expected decrease) below which a path has converged;
            ``None``: ``100 eps`` of the dtype (2.2e-14 in float64, 1.2e-5 in float32).
        step_tol: relative step ``max|u_new - u| / (1 + max|u|)`` below which it has converged;
            ``None``: as rtol.
        mu: Levenberg-Marquardt regularisation added to the input Hessian ``P_k`` of each LQ
            step (>= 0; 0 is Gauss-Newton).
        armijo: sufficient-decrease constant c of ``J(alpha) <= J + c alpha grad J . du``.
        backtrack: step-size factor of the line search (alpha = 1, backtrack, backtrack^2, ...).
        max_backtracks: smallest step tried is ``backtrack^max_backtracks``.
        cg_max_iter: conjugate-gradient steps of the implicit gradient (0: the Gauss-Newton
            approximation, one LQ solve; :mod:`lqtjax.core.ilqt_implicit`).
        cg_rtol: their relative residual; ``None``: ``eps^0.6`` (4e-10 in float64).
    """

    max_iter: int = 50
    rtol: float | None = None
    step_tol: float | None = None
    mu: float = 0.0
    armijo: float = 1e-4
    backtrack: float = 0.5
    max_backtracks: int = 20
    cg_max_iter: int = 50
    cg_rtol: float | None = None


class ILQTSolution(NamedTuple):
    """The result of :func:`ilqt`. ``...`` is the broadcast batch shape of the inputs.

    Attributes:
        x: ``(..., N+1, n)`` states, the rollout of ``u`` through the step function.
        u: ``(..., N, m)`` controls.
        y: ``(..., N+1, p)`` outputs.
        K: ``(..., N, m, n)`` feedback gains of the last LQ step (around the last linearisation):
            ``u_k + K_k (x_k - x[k])`` is the locally optimal feedback law (linearised at the
            iterate before the last line search; zero rows for inputs held at a limit;
            :func:`lqtjax.core.ilqt_gains.feedback_gains` recomputes them at ``(x, u)``).
        cost: ``(...)`` the true cost J of ``(x, u)``.
        iterations: ``(...)`` int32 accepted steps.
        status: ``(...)`` int32: ``CONVERGED`` (0), ``MAX_ITER`` (1), ``LINE_SEARCH_FAILED``
            (2), ``NON_FINITE`` (3), ``LIMITS_INVALID`` (4) (module docstring;
            ``lqtjax.core.ilqt.STATUS_NAMES``).
    """

    x: Array
    u: Array
    y: Array
    K: Array
    cost: Array
    iterations: Array
    status: Array


_State = st.State


def _tolerances(settings: ILQTSettings, dtype):
    eps = float(jnp.finfo(dtype).eps)
    rtol = 100 * eps if settings.rtol is None else settings.rtol
    step_tol = rtol if settings.step_tol is None else settings.step_tol
    cg_rtol = eps ** 0.6 if settings.cg_rtol is None else settings.cg_rtol
    return rtol, step_tol, cg_rtol


def _finite(*arrays):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in arrays]))


def _iteration(f, g, settings, prob: st.Problem, s: _State, box=None) -> _State:
    """One linearisation, LQ step and line search (module docstring); ``f(x, u)`` bound;
    ``box``: the input limits (:mod:`lqtjax.core.ilqt_limits`) or ``None``."""
    rtol, step_tol, _ = _tolerances(settings, s.J.dtype)
    A, B, C = st.linearise(f, g, prob.D, s.x, s.u)
    if box is None:
        step = st.gn_step(g, prob, s.x, s.u, A, B, C, settings.mu)
    else:
        step = lim.box_step(g, prob, box, s.x, s.u, A, B, C, settings.mu)
    lq_ok = _finite(A, B, C, step.K, step.k, step.du, step.slope)
    small = -step.slope <= rtol * jnp.abs(s.J)
    search = lq_ok & ~small

    def run(_):
        search = st.line_search if box is None else functools.partial(lim.line_search, box=box)
        return search(f, g, prob, s.x, s.u, s.J, step, settings.armijo, settings.backtrack,
                      settings.max_backtracks)

    def skip(_):
        return st.Trial(s.x, s.u, s.J, jnp.zeros_like(s.J), jnp.array(False), jnp.array(True))

    t = jax.lax.cond(search, run, skip, None)
    accepted = search & t.accepted
    moved = jnp.max(jnp.abs(t.u - s.u)) <= step_tol * (1 + jnp.max(jnp.abs(s.u)))
    converged = small | (accepted & ((s.J - t.J <= rtol * jnp.abs(s.J)) | moved))
    status = jnp.select([~lq_ok, converged, search & ~t.accepted & t.any_finite,
                         search & ~t.accepted], [NON_FINITE, CONVERGED, LINE_SEARCH_FAILED,
                                                 NON_FINITE], s.status)
    keep = lambda new, old: jnp.where(accepted, new, old)  # noqa: E731
    return _State(x=keep(t.x, s.x), u=keep(t.u, s.u), J=keep(t.J, s.J), K=step.K,
                  iterations=s.iterations + accepted.astype(jnp.int32),
                  status=status.astype(jnp.int32), done=~lq_ok | converged | (search & ~accepted))


def iterate(f, g, settings: ILQTSettings, prob: st.Problem, u_init: Array,
            box: lim.Box | None = None) -> _State:
    """The iteration of one path from ``u_init (N, m)`` (a ``lax.while_loop``); ``f``
    closure-converted (:func:`~lqtjax.core.ilqt_steps.bind`); ``box``: input limits or ``None``
    (``u_init`` is clipped into them)."""
    f = st.bind(f, prob)
    u_init = u_init if box is None else lim.clip(u_init, box)
    x = st.rollout(f, prob.x0, u_init)
    J = st.cost(g, prob, x, u_init)
    ok = _finite(x, J)
    status = jnp.where(ok, MAX_ITER, NON_FINITE)
    if box is not None:
        box_ok = lim.valid(box)
        ok, status = ok & box_ok, jnp.where(box_ok, status, LIMITS_INVALID)
    N, m, n = u_init.shape[0], u_init.shape[1], x.shape[1]
    s = _State(x, u_init, J, jnp.zeros((N, m, n), J.dtype), jnp.zeros((), jnp.int32),
               status.astype(jnp.int32), ~ok)
    return jax.lax.while_loop(lambda s: ~s.done & (s.iterations < settings.max_iter),
                              lambda s: _iteration(f, g, settings, prob, s, box), s)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2))
def _optimum(f, g, settings, prob, u_init, box):
    s = iterate(f, g, settings, prob, u_init, box)
    return s.u, (s.K, s.iterations, s.status)


def _optimum_fwd(f, g, settings, prob, u_init, box):
    out = _optimum(f, g, settings, prob, u_init, box)
    return out, (prob, out[0], box)


def _optimum_bwd(f, g, settings, res, cotangents):
    prob, u, box = res
    u_bar = cotangents[0]
    _, _, cg_rtol = _tolerances(settings, u.dtype)
    with jax.default_matmul_precision("highest"):
        if box is None:
            v = imp.hessian_solve(f, g, prob, u, u_bar, settings.cg_max_iter, cg_rtol)
            return imp.theta_cotangent(f, g, prob, u, v), jnp.zeros_like(u), None
        # through the active set at the optimum (lqtjax.core.ilqt_limits)
        free = (u > box.lo) & (u < box.hi)
        v, Hv = lim.hessian_solve(f, g, prob, u, u_bar, free, settings.cg_max_iter, cg_rtol)
        return (imp.theta_cotangent(f, g, prob, u, v), jnp.zeros_like(u),
                lim.box_cotangent(box, u, u_bar, Hv))


_optimum.defvjp(_optimum_fwd, _optimum_bwd)


def _one(f, g, settings, prob, u_init, box=None) -> ILQTSolution:
    u, (K, iterations, status) = _optimum(f, g, settings, prob, u_init, box)
    x = st.rollout(st.bind(f, prob), prob.x0, u)
    return ILQTSolution(x=x, u=u, y=st.outputs(g, prob.D, x), K=jax.lax.stop_gradient(K),
                        cost=st.cost(g, prob, x, u), iterations=iterations, status=status)


def _path_bwd(f, g, settings, prob, u, u_bar):
    """One path's cotangent of ``prob`` (:func:`_optimum_bwd`), for the batch's reverse mode."""
    return _optimum_bwd(f, g, settings, (prob, u, None), (u_bar,))[0]


def _many(f, g, settings, prob, axes, u_init) -> ILQTSolution:
    """:func:`_one` of a batch, ``prob``'s arrays batch-first ``(L, ...)`` along ``axes``,
    ``u_init (L, N, m)``: iterated with the batch last (:mod:`lqtjax.core.ilqt_batch`)."""
    rtol, step_tol, _ = _tolerances(settings, u_init.dtype)
    bwd = functools.partial(_path_bwd, f, g, settings)
    u, (K, iterations, status) = bt.optimum(f, g, settings, rtol, step_tol, axes, bwd, prob,
                                            u_init)
    x, y, cost = bt.trajectory(f, g, bt.lanes_problem(prob, axes, u.shape[0]), bt.to_lanes(u, 0))
    return ILQTSolution(x=bt.from_lanes(x), u=u, y=bt.from_lanes(y), K=jax.lax.stop_gradient(K),
                        cost=cost, iterations=iterations, status=status)


def _weights(weights, N, m, p, dtype):
    """``Q (..., N, p, p)``, ``P (..., N, m, m)``, ``S_N (..., p, p)`` (Q_N joins S)."""
    Q, P, S = weights
    if Q.ndim > 3:
        Q, Q_N = Q[..., :N, :, :], (Q[..., N, :, :] if Q.shape[-3] == N + 1 else 0.0)
    else:
        Q, Q_N = tv.per_step(Q, "Q", p, N, dtype)
    P = P if P.ndim > 3 else tv.per_step(P, "P", m, N, dtype)[0]
    S = S if S is not None and S.ndim > 2 else weight_matrix(S, p, "S", dtype)
    return Q, P, S + Q_N


def _check_settings(s: ILQTSettings) -> None:
    if not isinstance(s, ILQTSettings):
        raise TypeError(f"settings must be an lqtjax.ILQTSettings, got {type(s).__name__}")
    bad = [(name, v, want) for name, v, want, ok in (
        ("max_iter", s.max_iter, "an int >= 0", isinstance(s.max_iter, int) and s.max_iter >= 0),
        ("mu", s.mu, ">= 0", s.mu >= 0), ("armijo", s.armijo, "in (0, 0.5)", 0 < s.armijo < 0.5),
        ("backtrack", s.backtrack, "in (0, 1)", 0 < s.backtrack < 1),
        ("max_backtracks", s.max_backtracks, "an int >= 0",
         isinstance(s.max_backtracks, int) and s.max_backtracks >= 0),
        ("cg_max_iter", s.cg_max_iter, "an int >= 0",
         isinstance(s.cg_max_iter, int) and s.cg_max_iter >= 0)) if not ok]
    if bad:
        raise ValueError("; ".join(f"settings.{n} must be {w}, got {v!r}" for n, v, w in bad))


def _batched(a, batch, core):
    """``(a (B, *core) or a, in_axis)``: ``a`` broadcast to ``batch`` and flattened, or ``a``
    itself (axis ``None``) when it has no batch axes."""
    if a.ndim == core:
        return a, None
    a = jnp.broadcast_to(a, (*batch, *a.shape[a.ndim - core:]))
    return a.reshape((-1, *a.shape[len(batch):])), 0


@functools.partial(jax.jit, static_argnames=("step", "output_fn", "settings"))
def _ilqt(step, output_fn, settings, weights, reference, x0, u_init, u_ref, D, box=None):
    dtype = x0.dtype

    def f(x, u):
        return jnp.asarray(step(x, u), dtype)

    g = None if output_fn is None else (lambda x: jnp.asarray(output_fn(x), dtype))
    (N, m), p = u_init.shape[-2:], reference.shape[-1]
    # traced values that step closes over (a plant parameter under the caller's grad) become
    # arguments, so that the implicit gradient reaches them (Problem.params)
    f, params = jax.closure_convert(f, x0.reshape(-1, x0.shape[-1])[0], u_init[..., 0, :]
                                    .reshape(-1, m)[0])
    Q, P, S_N = _weights(weights, N, m, p, dtype)
    arrays = {"Q": (Q, 3), "P": (P, 3), "S_N": (S_N, 2), "r": (reference, 2), "u_ref": (u_ref, 2),
              "x0": (x0, 1), "u_init": (u_init, 2)}
    if box is not None:  # (..., N, m) input limits
        arrays.update(lo=(box.lo, 2), hi=(box.hi, 2))
    batch = jnp.broadcast_shapes(*(a.shape[:a.ndim - c] for a, c in arrays.values()))
    if not batch:
        return _one(f, g, settings, st.Problem(Q, P, S_N, reference, u_ref, x0, D,
                                               tuple(params)), u_init, box)
    flat = {k: _batched(a, batch, c) for k, (a, c) in arrays.items()}
    names = ("Q", "P", "S_N", "r", "u_ref", "x0")
    prob = st.Problem(*(flat[k][0] for k in names), D, tuple(params))
    axes = st.Problem(*(flat[k][1] for k in names), None, None)
    if box is None:  # the batch in lanes (lqtjax.core.ilqt_batch)
        L = int(np.prod(batch))
        sol = _many(f, g, settings, prob, axes, jnp.broadcast_to(flat["u_init"][0], (L, N, m)))
    else:  # control-limited steps: the per-path loop, vmap-ed
        boxes, box_axes = (lim.Box(flat["lo"][i], flat["hi"][i]) for i in (0, 1))
        sol = jax.vmap(functools.partial(_one, f, g, settings),
                       in_axes=(axes, flat["u_init"][1], box_axes))(prob, flat["u_init"][0],
                                                                   boxes)
    return jax.tree.map(lambda a: a.reshape((*batch, *a.shape[1:])), sol)


def ilqt(step, weights: Weights, reference: ArrayLike, x0: ArrayLike, u_init: ArrayLike, *,
         output=None, u_ref: ArrayLike | None = None, u_limits=None,
         settings: ILQTSettings | None = None) -> ILQTSolution:
    """Iterative LQT (Gauss-Newton with line search) of a nonlinear plant (module docstring).

    Minimises ``J = 1/2 sum_{k<N} (e_k'Q_k e_k + (u_k - u_ref_k)'P_k (u_k - u_ref_k))
    + 1/2 e_N'S_N e_N``, ``e_k = y_k - r_k``, subject to ``x_{k+1} = step(x_k, u_k)``.

    Args:
        step: ``step(x (n,), u (m,)) -> x_next (n,)``, any JAX-traceable function (an
            integrator of the plant's dynamics, ``mjx.step`` wrapped as a function of the state).
            Static: the compiled solve is reused for the same function object.
        weights: ``lqt.Weights(Q, P, S)`` as in :func:`lqtjax.solve_tv` (Q a scalar, ``(p,)``,
            ``(p, p)``, ``(N, p, p)`` or ``(N+1, p, p)``; P a scalar, ``(m,)``, ``(m, m)`` or
            ``(N, m, m)``, positive definite; S a scalar, ``(p,)``, ``(p, p)`` or ``None``).
            Weights per path: batch axes before the per-step form, ``Q (..., N | N+1, p, p)``,
            ``P (..., N, m, m)``, ``S (..., p, p)``.
        reference: ``(..., N+1, p)`` r_0..r_N.
        x0: ``(..., n)`` initial state.
        u_init: ``(..., N, m)`` initial controls (a warm start, e.g. a linear LQT's plan).
        output: ``None`` (y = x), a ``(p, n)`` matrix D (y = D x) or a function
            ``g(x (n,)) -> y (p,)`` (static, as ``step``; linearised by ``jax.jacfwd`` each
            iteration; unlike ``step``, values it closes over get no gradient: under
            ``jax.grad`` JAX raises ``CustomVJPException`` if they are traced).
        u_ref: ``(..., N, m)`` control reference, default zeros.
        u_limits: ``None`` (no limits) or a pair ``(lo, hi)`` of input bounds
            ``lo_k <= u_k <= hi_k``, each a scalar, ``(m,)`` per input, ``(N, m)`` per step or
            ``(..., N, m)`` per path (``-inf``/``inf``: no bound), cast to the solve's dtype.
            Control-limited Gauss-Newton steps (:mod:`lqtjax.core.ilqt_limits`): ``u_init`` is
            clipped into the box and every iterate, ``u`` included, satisfies it exactly; the
            status is that of the limited problem (``CONVERGED``: a KKT point with the box),
            ``LIMITS_INVALID`` (4) for an empty or NaN box that was traced (concrete ones
            raise). ``jax.grad`` goes through the active set at the optimum, limits included.
        settings: :class:`ILQTSettings` (``None``: the defaults).

    Leading batch axes (``...``) of reference, x0, u_init, u_ref and the weights broadcast
    together; each path iterates on its own (:mod:`lqtjax.core.ilqt_batch`; with ``u_limits``
    the per-path loop, ``vmap``-ed).

    Returns:
        :class:`ILQTSolution`, in the promoted dtype of the arrays (float32 stays float32). It
        never raises on a path's failure: read ``status`` (0 converged).

    Raises:
        TypeError / ValueError: at trace time, on bad types, shapes or settings, naming the
            argument (:func:`lqtjax.core.ilqt_checks.check_ilqt`).

    Compiled at its entry (``jax.jit``; a new shape, dtype, ``step``, ``output`` or settings
    compiles anew); works under ``jax.jit``/``jax.vmap``; ``jax.grad`` of the results with
    respect to weights, reference, x0, u_ref and traced values that ``step`` closes over is the
    implicit gradient at the optimum (``K``, ``iterations`` and ``status`` carry none); with
    ``u_limits``, through the active set (the bounds of held inputs get gradients too).
    """
    settings = ILQTSettings() if settings is None else settings
    _check_settings(settings)
    D = None if output is None or callable(output) else output
    names = ("weights.Q", "weights.P", "weights.S", "reference", "x0", "u_init", "u_ref",
             "output")
    dtype = V.result_dtype(*weights, reference, x0, u_init, u_ref, D, names=names)
    batch = ck.check_ilqt(step, weights, reference, x0, u_init, output, u_ref, dtype)
    box = None
    if u_limits is not None:
        lim_batch = lim.check_limits(u_limits, *np.shape(u_init)[-2:])
        try:
            np.broadcast_shapes(batch, lim_batch)
        except ValueError:
            raise ValueError(f"u_limits: batch axes {lim_batch} do not broadcast with the "
                             f"inputs' {batch}") from None
        box = lim.Box(*(jnp.broadcast_to(jnp.asarray(a, dtype), np.broadcast_shapes(
            np.shape(a), np.shape(u_init)[-2:])) for a in u_limits))
    x0, u_init, reference = (jnp.asarray(a, dtype) for a in (x0, u_init, reference))
    n, (N, m) = x0.shape[-1], u_init.shape[-2:]
    u_ref = jnp.zeros((N, m), dtype) if u_ref is None else jnp.asarray(u_ref, dtype)
    if output is None:
        D = jnp.eye(n, dtype=dtype)
    elif D is not None:
        D = jnp.asarray(D, dtype)
    W = Weights(*(None if w is None else jnp.asarray(w, dtype) for w in weights))
    with jax.default_matmul_precision("highest"):  # as lqt.solve: no TF32 on GPUs
        return _ilqt(step, output if callable(output) else None, settings, W, reference, x0,
                     u_init, u_ref, D, box)
