"""The Riccati pass: R(t) of (15)-(16) backward in time, and the feedback gain G = -P^-1 B' R (14).

The pass depends on the plant and the weights only, never on the reference, so one pass serves a
whole batch of references. Three interchangeable implementations share one output type:

- ``continuous``: (15) integrated backward from R(t_f) = D' S D (16) by classical RK4 with step dt,
  symmetrised each step; the gain at each step's midpoint comes from a cubic Hermite interpolant of
  R (4th order, like RK4), for the 4th-order adjoint and forward passes.
- ``discrete``: the Riccati difference equation of the zero-order-hold problem
  J_d = 1/2 e_N' S e_N + dt/2 sum_k (e_k' Q e_k + u_k' P u_k), in Joseph form.
- ``infinite``: the constant stabilising solution of the algebraic Riccati equation (t_f -> inf).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax import are
from lqtjax._affine import mm, spd_solve
from lqtjax.systems import LinearSystem
from lqtjax.weights import Weights


class RiccatiSolution(NamedTuple):
    """Output of the Riccati pass on the grid t_k = k dt, k = 0..N.

    Attributes:
        R: ``(N+1, n, n)`` Riccati matrix (15) (discrete: of the difference equation).
        G: ``(N+1, m, n)`` feedback gain (14). Discrete: ``G[N]`` repeats ``G[N-1]``.
        G_mid: ``(N, m, n)`` continuous: the gain at ``t_k + dt/2``; discrete: the gain held over
            step k (``G[:-1]``).
        F: ``(N+1, m, n)`` feedforward gain on the adjoint: continuous ``u_k = G_k x_k + F_k h_k``
            with ``F = -P^-1 B'`` (13); discrete ``u_k = G_k x_k + F_k h_{k+1}`` with
            ``F_k = -(dt P + Bd' R_{k+1} Bd)^-1 Bd'`` (``F[N]`` repeats ``F[N-1]``).
    """

    R: Array
    G: Array
    G_mid: Array
    F: Array


def _symmetrise(R: Array) -> Array:
    return 0.5 * (R + jnp.swapaxes(R, -1, -2))


def rk4(f0, fm, f1, y, h):
    """One classical RK4 step of ``y' = f(t, y)`` given ``f`` at the start, middle and end."""
    k1 = f0(y)
    k2 = fm(y + 0.5 * h * k1)
    k3 = fm(y + 0.5 * h * k2)
    k4 = f1(y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def hermite_mid(y0, y1, dy0, dy1, h):
    """Cubic Hermite interpolant at the midpoint of a step of length ``h`` (error O(h^4))."""
    return 0.5 * (y0 + y1) + (h / 8.0) * (dy0 - dy1)


def _riccati_rhs(R, A, BPB, Qx):
    """-dR/dt of (15): dR/dtau with tau = t_f - t."""
    return mm(R, A) + mm(A.T, R) - mm(mm(R, BPB), R) + Qx


def _continuous_R(system: LinearSystem, W: Weights, dt: float, n_steps: int, horizon: str):
    """R on the grid and at the step midpoints, ``(N+1, n, n)`` and ``(N, n, n)``."""
    A, B, D = system
    Qx = D.T @ W.Q @ D
    BPB = B @ jnp.linalg.solve(W.P, B.T)
    if horizon == "infinite":
        X = _symmetrise(are.solve_continuous_are(A, B, Qx, W.P))
        return (jnp.broadcast_to(X, (n_steps + 1, *X.shape)),
                jnp.broadcast_to(X, (n_steps, *X.shape)))
    f = lambda R: _riccati_rhs(R, A, BPB, Qx)  # noqa: E731

    def step(R_next, _):
        R = _symmetrise(rk4(f, f, f, R_next, dt))  # (15) backward one step
        return R, R

    R_final = D.T @ W.S @ D  # (16)
    _, R_head = jax.lax.scan(step, R_final, None, length=n_steps, reverse=True)
    R = jnp.concatenate([R_head, R_final[None]], axis=0)
    fR = jax.vmap(f)(R)  # dR/dt = -f
    R_mid = _symmetrise(hermite_mid(R[:-1], R[1:], -fR[:-1], -fR[1:], dt))
    return R, R_mid


def riccati_pass(problem, n_steps: int) -> RiccatiSolution:
    """The Riccati pass of ``problem`` on a grid of ``n_steps + 1`` points.

    Args:
        problem: ``lqtjax.problem.Problem`` (plant, full weight matrices, dt, method, horizon).
        n_steps: N.

    Returns:
        ``RiccatiSolution`` (shapes in its docstring).
    """
    run = riccati_continuous if problem.method == "continuous" else riccati_discrete
    return run(problem, n_steps)


def riccati_continuous(problem, n_steps: int) -> RiccatiSolution:
    """Riccati pass (15)-(16) of the continuous problem by RK4; gains (14).

    ``horizon="finite"``: R(t_f) = D'SD; ``"infinite"``: the constant ARE solution.
    """
    system, W = problem.system, problem.weights
    R, R_mid = _continuous_R(system, W, problem.dt, n_steps, problem.horizon)
    F = -jnp.linalg.solve(W.P, system.B.T)  # (m, n)
    G, G_mid = F @ R, F @ R_mid  # (14)
    return RiccatiSolution(R, G, G_mid, jnp.broadcast_to(F, G.shape))


def _discrete_gains(R_next, Ad, Bd, Pd):
    n = Ad.shape[0]
    BR = mm(Bd.T, R_next)
    M = Pd + mm(BR, Bd)
    GF = -spd_solve(M, jnp.concatenate([mm(BR, Ad), Bd.T], axis=1))
    return GF[:, :n], GF[:, n:]


def riccati_discrete(problem, n_steps: int) -> RiccatiSolution:
    """Riccati difference equation of the zero-order-hold problem (a sampled controller).

    With ``Ad, Bd = zoh(A, B, dt)``, ``Qd = dt D'QD`` and ``Pd = dt P``:
    ``G_k = -(Pd + Bd' R_{k+1} Bd)^-1 Bd' R_{k+1} Ad`` and, in Joseph form,
    ``R_k = Qd + G_k' Pd G_k + (Ad + Bd G_k)' R_{k+1} (Ad + Bd G_k)``, ``R_N = D'SD``.

    ``horizon="infinite"``: the constant DARE solution.
    """
    D, W, dt, horizon = problem.system.D, problem.weights, problem.dt, problem.horizon
    Ad, Bd = problem.discrete
    Qd, Pd = dt * (D.T @ W.Q @ D), dt * W.P
    if horizon == "infinite":
        X = _symmetrise(are.solve_discrete_are(Ad, Bd, Qd, Pd))
        G, F = _discrete_gains(X, Ad, Bd, Pd)
        R = jnp.broadcast_to(X, (n_steps + 1, *X.shape))
        G_all = jnp.broadcast_to(G, (n_steps + 1, *G.shape))
        return RiccatiSolution(R, G_all, G_all[:-1], jnp.broadcast_to(F, G_all.shape))

    def step(R_next, _):
        G, F = _discrete_gains(R_next, Ad, Bd, Pd)
        Acl = Ad + mm(Bd, G)
        R = _symmetrise(Qd + mm(mm(G.T, Pd), G) + mm(mm(Acl.T, R_next), Acl))
        return R, (R, G, F)

    R_final = D.T @ W.S @ D
    _, (R_head, G, F) = jax.lax.scan(step, R_final, None, length=n_steps, reverse=True)
    R = jnp.concatenate([R_head, R_final[None]], axis=0)
    G_all = jnp.concatenate([G, G[-1:]], axis=0)
    F_all = jnp.concatenate([F, F[-1:]], axis=0)
    return RiccatiSolution(R, G_all, G, F_all)
