"""``lqt.solve``: the entry point that joins the Riccati, adjoint and forward passes."""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax import _validation as V
from lqtjax._affine import mv
from lqtjax.adjoint import adjoint_pass, terminal_adjoint
from lqtjax.maps import broadcast_maps, step_maps
from lqtjax.riccati import riccati_pass
from lqtjax.schemes import SCHEMES
from lqtjax.strategies import STRATEGIES, choose
from lqtjax.systems import LinearSystem
from lqtjax.trajectory import forward_pass
from lqtjax.weights import Weights, as_matrices

OUTPUTS = ("x", "u", "y", "h", "G", "R", "cost")

# Bits of ``Solution.status`` (0: every check passed).
STATUS_REFERENCE_NONFINITE = 1  # this reference holds NaN/inf
STATUS_ARE_UNCERTIFIED = 2  # infinite horizon: the ARE solution does not stabilise the loop
STATUS_RESULT_NONFINITE = 4  # the solve overflowed (too stiff for the dtype)
STATUS_X0_NONFINITE = 8  # this reference's x0 holds NaN/inf
STATUS_MODEL_NONFINITE = 16  # the system or the weights hold NaN/inf
STATUS_WEIGHTS_INVALID = 32  # P not positive definite, or Q or S not positive semidefinite
STATUS_MESSAGES = {
    STATUS_REFERENCE_NONFINITE: "reference contains NaN or inf",
    STATUS_X0_NONFINITE: "x0 contains NaN or inf",
    STATUS_MODEL_NONFINITE: "the system or the weights contain NaN or inf",
    STATUS_WEIGHTS_INVALID: (
        "the weights are invalid: P must be symmetric positive definite, Q and S symmetric "
        "positive semidefinite (lqtjax._validation.weight_diagnostics)"),
    STATUS_ARE_UNCERTIFIED: (
        "horizon='infinite': the algebraic Riccati solution failed its certificate (the closed "
        "loop is not stable): the plant is not stabilisable or an unstable mode is not observed "
        "through Q, or the problem is too ill-conditioned for the dtype; use horizon='finite', "
        "weight the unobserved output, or solve in float64"),
    STATUS_RESULT_NONFINITE: (
        "the solve produced non-finite values: the weights or the plant are too stiff for this "
        "dt or overflow the dtype; reduce dt, rescale the problem or solve in float64"),
}


class Solution(NamedTuple):
    """The optimal tracking solution on the grid t_k = k dt, k = 0..N.

    ``...`` is the batch shape of the reference. R and G do not depend on the reference and
    carry no batch axes. A field not asked for in ``solve(..., outputs=...)`` is ``None``.

    Attributes:
        t: ``(N+1,)`` times [s].
        x: ``(..., N+1, n)`` optimal trajectory (19).
        u: ``(..., N+1, m)`` optimal control (13). Discrete: ``u[..., N, :]`` repeats
            ``u[..., N-1, :]`` (the last held control; it does not enter the cost).
        y: ``(..., N+1, p)`` output D x.
        h: ``(..., N+1, n)`` adjoint (17)-(18).
        G: ``(N+1, m, n)`` feedback gains (14). Discrete: ``G[N]`` repeats ``G[N-1]``.
        R: ``(N+1, n, n)`` Riccati solution (15)-(16).
        cost: ``(...)`` the index J of (12) (discrete: J_d), per reference.
        status: ``(...)`` int32 per reference, 0 when every check passed, else an OR of the
            ``STATUS_*`` bits of :mod:`lqtjax.solve` (:func:`check` explains them). Computed on
            the device in the same compiled call, so it is there under ``jit`` too.
    """

    t: Array
    x: Array | None
    u: Array | None
    y: Array | None
    h: Array | None
    G: Array | None
    R: Array | None
    cost: Array | None
    status: Array | None = None


def feedforward(sol: Solution) -> Array:
    """The feedforward part of the control, ``u - G x``: ``(..., N+1, m)``.

    With it the optimal control is the time-varying affine state feedback
    ``u_k = G_k x_k + f_k``, which is how a controller applies the solution to a real plant.
    """
    return sol.u - jnp.einsum("kmn,...kn->...km", sol.G, sol.x)


def status_messages(status) -> list[str]:
    """The messages of the bits set in ``status`` (an int or an int array, OR-ed over it)."""
    code = int(np.bitwise_or.reduce(np.asarray(status, np.int64).ravel(), initial=0))
    return [msg for bit, msg in STATUS_MESSAGES.items() if code & bit]


def check(sol: Solution) -> Solution:
    """Raise ``ValueError`` if ``sol.status`` flags a failed check; return ``sol`` otherwise.

    For use after a solve under the caller's ``jax.jit`` (where ``solve`` cannot raise)::

        sol = lqt.check(jax.jit(my_fn)(...))

    Raises:
        ValueError: listing every failed check, and how many references are affected.
    """
    status = np.asarray(sol.status)
    bad = int(np.count_nonzero(status))
    if bad:
        msgs = "; ".join(status_messages(status))
        raise ValueError(f"lqtjax.solve: {bad} of {status.size} references failed: {msgs}")
    return sol


def _finite_rows(a: Array) -> Array:
    """``(N+1, k, B) -> (B,)``: whether every entry of each reference is finite."""
    return jnp.all(jnp.isfinite(a), axis=(0, 1))


@functools.partial(jax.jit, static_argnames=("dt", "method", "horizon", "strategy", "outputs"))
def _solve(system, W, reference, x0, *, dt, method, horizon, strategy, outputs):
    return _solve_traced(system, W, reference, x0, dt=dt, method=method, horizon=horizon,
                         strategy=strategy, outputs=outputs)


def _solve_traced(system, W, reference, x0, *, dt, method, horizon, strategy, outputs):
    batch_shape, n_steps = reference.shape[:-2], reference.shape[-2] - 1
    n = system.n_states
    # batch-last inside the passes: (N+1, p, B); see lqtjax._affine
    r = jnp.moveaxis(reference.reshape((-1, *reference.shape[-2:])), 0, -1)
    x0 = jnp.broadcast_to(x0, (*batch_shape, n)).reshape((-1, n)).T
    scheme, strat = SCHEMES[method], choose(strategy)
    model = scheme.prepare(system, W, dt)
    ric = riccati_pass(scheme, model, strat, n_steps, horizon)  # once for the whole batch
    if horizon == "finite":
        maps = step_maps(model.element, ric.R[1:])
    else:
        constant = step_maps(model.element, ric.R[:1])
        maps = broadcast_maps(constant, n_steps)
        if getattr(strat, "constant_phi", False):  # a (1, n, n) Phi: read once, not N times
            maps = maps._replace(Phi=constant.Phi)
    h = adjoint_pass(strat, maps, r, terminal_adjoint(scheme, model, ric.R[0], r[-1], horizon))
    x = forward_pass(strat, maps, h, r, x0)
    gains = scheme.gains(model, ric.R)
    want = set(outputs)
    u = scheme.control(gains, x, h, r) if want & {"u", "cost"} else None
    J = scheme.cost(model, gains, x, u, h, r) if "cost" in want else None

    def public(a):  # (N+1, k, B) -> (..., N+1, k)
        return jnp.moveaxis(a, -1, 0).reshape((*batch_shape, *a.shape[:-1]))

    model_ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in (*system, *W)]))
    weights_ok = (V.weight_diagnostics(W.P, definite=True, xp=jnp).ok
                  & V.weight_diagnostics(W.Q, definite=False, xp=jnp).ok
                  & V.weight_diagnostics(W.S, definite=False, xp=jnp).ok)
    r_ok, x0_ok = _finite_rows(r), _finite_rows(x0[None])
    in_ok = r_ok & x0_ok & model_ok
    out_ok = _finite_rows(x) & _finite_rows(h) & jnp.all(jnp.isfinite(ric.R))
    if u is not None:
        out_ok &= _finite_rows(u)
    if J is not None:
        out_ok &= jnp.isfinite(J)
    status = (jnp.where(r_ok, 0, STATUS_REFERENCE_NONFINITE)
              | jnp.where(x0_ok, 0, STATUS_X0_NONFINITE)
              | jnp.where(model_ok, 0, STATUS_MODEL_NONFINITE)
              | jnp.where(weights_ok | ~model_ok, 0, STATUS_WEIGHTS_INVALID)
              | jnp.where(ric.ok | ~in_ok, 0, STATUS_ARE_UNCERTIFIED)
              | jnp.where(out_ok | ~in_ok, 0, STATUS_RESULT_NONFINITE)).astype(jnp.int32)
    pick = {
        "x": lambda: public(x), "u": lambda: public(u), "h": lambda: public(h),
        "y": lambda: public(mv(system.D, x)), "G": lambda: gains.G, "R": lambda: ric.R,
        "cost": lambda: J.reshape(batch_shape),
    }
    fields = {name: (pick[name]() if name in want else None) for name in OUTPUTS}
    t = dt * jnp.arange(n_steps + 1, dtype=x.dtype)
    return Solution(t=t, status=status.reshape(batch_shape), **fields)


def _check_outputs(outputs) -> tuple[str, ...]:
    if isinstance(outputs, str):
        outputs = (outputs,)
    outputs = tuple(outputs)
    bad = [o for o in outputs if o not in OUTPUTS]
    if bad or not outputs:
        raise ValueError(f"outputs must be a non-empty tuple of names from {OUTPUTS}, got "
                         f"{outputs!r}")
    return tuple(o for o in OUTPUTS if o in outputs)  # canonical order: one compile per set


def solve(system: LinearSystem, weights: Weights, reference: ArrayLike, dt: float,
          x0: ArrayLike | None = None, *, method: str = "continuous",
          horizon: str = "finite", strategy: str = "auto",
          outputs: tuple[str, ...] = OUTPUTS) -> Solution:
    """Linear quadratic optimal tracking of sampled references (paper §3, eqs. (10)-(19)).

    Minimises J = 1/2 e(t_f)' S e(t_f) + 1/2 int (e' Q e + u' P u) dt with e = r - D x for
    x' = A x + B u. The Riccati pass runs once and is shared by every reference of the batch; the
    adjoint and forward passes run per reference (batched).

    Args:
        system: ``LinearSystem`` with ``A (n, n)``, ``B (n, m)``, ``D (p, n)``.
        weights: ``Weights(Q, P, S)``; each a scalar, a diagonal vector or a full matrix.
        reference: ``(..., N+1, p)`` samples r_k at t_k = k dt (straight lines in between for
            ``method="continuous"``); any number of leading batch axes; N >= 1.
        dt: sample period [s], a Python float (static: a new dt compiles anew).
        x0: initial state, ``(n,)`` or broadcastable to ``(..., n)``; default zeros.
        method: ``"continuous"`` (the paper's problem, solved exactly for r linear between the
            samples: x, u, h, R, G exact at the samples and J exact, for any dt up to the
            conditioning bound ``rho(H) dt <= schemes.CONTINUOUS_RHO_DT_MAX``) or
            ``"discrete"`` (exact zero-order-hold problem of a sampled controller, cost
            J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k' Q e_k + u_k' P u_k)).
        horizon: ``"finite"``; ``"infinite"``: the constant gain of the algebraic Riccati
            equation, with the reference continuing past t_f as held at ``r_N`` (the adjoint
            ends at its steady state, so a held reference is tracked to the end); or
            ``"infinite_paper"``: the same gain with the paper's ``h(t_f) = 0`` (43), which
            releases the reference near the end. S does not enter an infinite-horizon design but
            still enters ``cost``.
        strategy: ``"sequential"`` (``lax.scan``), ``"blocked"`` (two-level scans,
            O(sqrt N) depth, compiles like sequential), ``"parallel"``
            (``lax.associative_scan``, O(log N) depth), ``"fused"`` (the adjoint and forward
            passes as Pallas kernels, one per pass, for large batches on a GPU; interpreted,
            slowly, on other backends; reverse-mode derivatives only) or ``"auto"`` (README,
            "Strategies"). All give the same solution to rounding.
        outputs: the fields to compute, from ``("x", "u", "y", "h", "G", "R", "cost")``;
            the others are ``None`` (the cost and u cost extra work; ask only for what you use).

    Returns:
        ``Solution`` (shapes in its docstring), in the promoted dtype of the inputs.

    Raises:
        ValueError / TypeError: on bad shapes and dtypes (also at trace time under ``jit``),
            and, for concrete inputs, on bad values: P not symmetric positive definite, Q or S
            not symmetric positive semidefinite, (A, B) not stabilisable for an infinite
            horizon, dt beyond the continuous scheme's conditioning bound, and any failed
            device-side check of ``Solution.status`` (non-finite input or result, uncertified
            ARE solution). Under a user's ``jit``/``vmap``/``grad`` the value checks on traced
            arrays cannot raise: read ``sol.status`` or call :func:`check` on the result.

    ``solve`` is jit-compiled at its entry and works under ``jax.jit``, ``jax.vmap`` (over
    weights, systems or references) and ``jax.grad``/``jax.jvp``.
    """
    dt = V.check_options(method, horizon, dt)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    outputs = _check_outputs(outputs)
    V.check_inputs(system, weights, reference, x0)
    V.check_system(system)
    reference = jnp.asarray(reference)
    w_arrays = tuple(weights) if isinstance(weights, Weights) else ()
    dtype = V.result_dtype(*system, *w_arrays, reference, x0)
    system = LinearSystem(*(jnp.asarray(a, dtype) for a in system))
    W = as_matrices(weights, system.n_outputs, system.n_inputs, dtype)
    batch_shape, _ = V.check_reference(reference.shape, system.n_outputs, system.D.shape)
    x0 = jnp.zeros((system.n_states,), dtype) if x0 is None else jnp.asarray(x0, dtype)
    V.check_x0(x0.shape, batch_shape, system.n_states)
    V.check_values(system, W, None, None, dt, method, horizon)  # small matrices only
    # full float32 products on GPUs (no TF32); set around the call so that it keys the compile
    with jax.default_matmul_precision("highest"):
        sol = _solve(system, W, reference.astype(dtype), x0, dt=dt, method=method,
                     horizon=horizon, strategy=strategy, outputs=outputs)
    status = V.concrete(sol.status)
    if status is not None and status.size and np.any(status):
        raise ValueError(f"lqtjax.solve (method={method!r}, horizon={horizon!r}, dt={dt}): "
                         + "; ".join(status_messages(status)))
    return sol
