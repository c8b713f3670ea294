"""``lqt.solve``: the entry point that joins the Riccati, adjoint and forward passes."""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax import _validation as V
from lqtjax._affine import mv
from lqtjax.adjoint import adjoint_maps, adjoint_pass
from lqtjax.cost import cost_continuous, cost_discrete
from lqtjax.problem import make_problem
from lqtjax.riccati import riccati_pass
from lqtjax.systems import LinearSystem
from lqtjax.trajectory import control, forward_maps, forward_pass
from lqtjax.weights import Weights, as_matrices


class Solution(NamedTuple):
    """The optimal tracking solution on the grid t_k = k dt, k = 0..N.

    ``...`` is the batch shape of the reference. R and G do not depend on the reference and
    carry no batch axes.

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
    """

    t: Array
    x: Array
    u: Array
    y: Array
    h: Array
    G: Array
    R: Array
    cost: Array


def feedforward(sol: Solution) -> Array:
    """The feedforward part of the control, ``u - G x``: ``(..., N+1, m)``.

    With it the optimal control is the time-varying affine state feedback
    ``u_k = G_k x_k + f_k``, which is how a controller applies the solution to a real plant.
    """
    return sol.u - jnp.einsum("kmn,...kn->...km", sol.G, sol.x)


@functools.partial(jax.jit, static_argnames=("dt", "method", "horizon"))
def _solve(system, W, reference, x0, *, dt, method, horizon):
    batch_shape, n_steps = reference.shape[:-2], reference.shape[-2] - 1
    n = system.n_states
    # batch-last inside the passes: (N+1, p, B); see lqtjax._affine
    r = jnp.moveaxis(reference.reshape((-1, *reference.shape[-2:])), 0, -1)
    x0 = jnp.broadcast_to(x0, (*batch_shape, n)).reshape((-1, n)).T
    problem = make_problem(system, W, dt, method, horizon)
    ric = riccati_pass(problem, n_steps)  # once for the whole batch
    h = adjoint_pass(adjoint_maps(problem, ric), r)
    x = forward_pass(forward_maps(problem, ric), h, r, x0)
    u = control(method, ric, x, h)
    if method == "continuous":
        J = cost_continuous(problem, ric, x, u, h, r)
    else:
        J = cost_discrete(problem, x, u, r)

    def public(a):  # (N+1, k, B) -> (..., N+1, k)
        return jnp.moveaxis(a, -1, 0).reshape((*batch_shape, *a.shape[:-1]))

    y = mv(system.D, x)
    x, u, h, y = map(public, (x, u, h, y))
    t = dt * jnp.arange(n_steps + 1, dtype=x.dtype)
    sol = Solution(t, x, u, y, h, ric.G, ric.R, J.reshape(batch_shape))
    ok = jnp.all(jnp.isfinite(J)) & jnp.all(jnp.isfinite(ric.R[0]))
    return sol, ok


def solve(system: LinearSystem, weights: Weights, reference: ArrayLike, dt: float,
          x0: ArrayLike | None = None, *, method: str = "continuous",
          horizon: str = "finite") -> Solution:
    """Linear quadratic optimal tracking of sampled references (paper §3, eqs. (10)-(19)).

    Minimises J = 1/2 e(t_f)' S e(t_f) + 1/2 int (e' Q e + u' P u) dt with e = r - D x for
    x' = A x + B u. The Riccati pass runs once and is shared by every reference of the batch; the
    adjoint and forward passes run per reference (vmapped).

    Args:
        system: ``LinearSystem`` with ``A (n, n)``, ``B (n, m)``, ``D (p, n)``.
        weights: ``Weights(Q, P, S)``; each a scalar, a diagonal vector or a full matrix.
        reference: ``(..., N+1, p)`` samples r_k at t_k = k dt (straight lines in between for
            ``method="continuous"``); any number of leading batch axes; N >= 1.
        dt: sample period [s], a Python float (static: a new dt compiles anew).
        x0: initial state, ``(n,)`` or broadcastable to ``(..., n)``; default zeros.
        method: ``"continuous"`` (the paper: RK4 on (15)-(19), 4th order in dt) or
            ``"discrete"`` (exact zero-order-hold problem of a sampled controller, cost
            J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k' Q e_k + u_k' P u_k)).
        horizon: ``"finite"`` or ``"infinite"`` (constant gain from the algebraic Riccati
            equation, h(t_f) = 0; S does not enter the design but still enters ``cost``).

    Returns:
        ``Solution`` (shapes in its docstring), in the promoted dtype of the inputs.

    Raises:
        ValueError / TypeError: on bad shapes (also at trace time under ``jit``) and, for
            concrete inputs, on bad values: NaN/inf, P not symmetric positive definite, Q or S
            not symmetric positive semidefinite, (A, B) not stabilisable for
            ``horizon="infinite"``, dt too large for RK4, and non-finite results. Under a
            user's ``jit``/``vmap``/``grad`` the value checks on traced arrays are skipped;
            check ``jnp.isfinite(sol.cost)`` there.

    ``solve`` is jit-compiled at its entry and works under ``jax.jit``, ``jax.vmap`` (over
    weights, systems or references) and ``jax.grad``/``jax.jvp``.
    """
    dt = V.check_options(method, horizon, dt)
    V.check_system(system)
    reference = jnp.asarray(reference)
    w_arrays = tuple(weights) if isinstance(weights, Weights) else ()
    dtype = V.result_dtype(*system, *w_arrays, reference, x0)
    system = LinearSystem(*(jnp.asarray(a, dtype) for a in system))
    W = as_matrices(weights, system.n_outputs, system.n_inputs, dtype)
    batch_shape, _ = V.check_reference(reference.shape, system.n_outputs, system.D.shape)
    x0 = jnp.zeros((system.n_states,), dtype) if x0 is None else jnp.asarray(x0, dtype)
    V.check_x0(x0.shape, batch_shape, system.n_states)
    V.check_values(system, W, reference, x0, dt, method, horizon)
    sol, ok = _solve(system, W, reference.astype(dtype), x0, dt=dt, method=method,
                     horizon=horizon)
    ok = V.concrete(ok)
    if ok is not None and not bool(ok) and math.prod(batch_shape) > 0:
        raise ValueError(
            f"lqtjax.solve produced non-finite values (method={method!r}, dt={dt}): the weights "
            "or the plant are too stiff for this dt (or overflow the dtype); reduce dt, use "
            "method='discrete', or rescale the problem"
        )
    return sol
