"""The performance index (12) of solved trajectories, per reference (batch-last inputs)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lqtjax._affine import bmv, linear_maps, mv, quad
from lqtjax.riccati import RiccatiSolution, hermite_mid
from lqtjax.trajectory import adjoint_slope


def _running(problem, e, u):
    """1/2 (e' Q e + u' P u); batch-last ``(..., p, B)``, ``(..., m, B)`` -> ``(..., B)``."""
    W = problem.weights
    return 0.5 * (quad(W.Q, e) + quad(W.P, u))


def _terminal(problem, x: Array, r: Array) -> Array:
    e_N = r[-1] - problem.system.D @ x[-1]
    return 0.5 * quad(problem.weights.S, e_N)


def cost_discrete(problem, x, u, r) -> Array:
    """J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k' Q e_k + u_k' P u_k).

    Args:
        problem: the ``Problem``.
        x: ``(N+1, n, B)``; u: ``(N+1, m, B)`` (``u[N]`` unused); r: ``(N+1, p, B)``.

    Returns:
        ``(B,)``.
    """
    e = r[:-1] - mv(problem.system.D, x[:-1])
    running = _running(problem, e, u[:-1]).sum(axis=0)
    return problem.dt * running + _terminal(problem, x, r)


def _midpoint_step(problem, F):
    """(e, u) at t_k + dt/2 from z = [x_k; x_{k+1}; h_k; h_{k+1}; r_k; r_{k+1}] (linear in z).

    x and h from cubic Hermite interpolants (slopes A x + B u and (17)), u from (13).
    """
    system, dt = problem.system, problem.dt
    A, B, D = system
    DQ = D.T @ problem.weights.Q
    n, p = DQ.shape

    def step(gains, z):
        G0, Gm, G1 = gains
        x0, x1, h0, h1 = (z[i * n:(i + 1) * n] for i in range(4))
        r0, r1 = z[4 * n:4 * n + p], z[4 * n + p:]
        dx0 = A @ x0 + B @ (G0 @ x0 + F @ h0)
        dx1 = A @ x1 + B @ (G1 @ x1 + F @ h1)
        xm = hermite_mid(x0, x1, dx0, dx1, dt)
        hm = hermite_mid(h0, h1, adjoint_slope(system, DQ, G0, h0, r0),
                         adjoint_slope(system, DQ, G1, h1, r1), dt)
        return jnp.concatenate([0.5 * (r0 + r1) - D @ xm, Gm @ xm + F @ hm])

    return step


def cost_continuous(problem, ric: RiccatiSolution, x, u, h, r) -> Array:
    """J of (12) for the continuous solution, by Simpson's rule on every step.

    Midpoint values come from cubic Hermite interpolants of x (slope A x + B u) and h (slope
    (17)), and u at the midpoint from (13), so the quadrature is 4th order like the RK4 passes.
    The midpoint map is linear and built once per problem (see ``lqtjax._affine``).

    Args:
        problem: the ``Problem``.
        ric: its Riccati pass.
        x: ``(N+1, n, B)``; u: ``(N+1, m, B)``; h: ``(N+1, n, B)``; r: ``(N+1, p, B)``.

    Returns:
        ``(B,)``.
    """
    n, p = problem.system.n_states, problem.system.n_outputs
    (M,) = linear_maps(_midpoint_step(problem, ric.F[0]), (ric.G[:-1], ric.G_mid, ric.G[1:]),
                       (4 * n + 2 * p,), x.dtype)
    z = jnp.concatenate([x[:-1], x[1:], h[:-1], h[1:], r[:-1], r[1:]], axis=1)
    eu_mid = bmv(M, z)
    Lm = _running(problem, eu_mid[:, :p], eu_mid[:, p:])
    L = _running(problem, r - mv(problem.system.D, x), u)
    simpson = L[:-1] + 4.0 * Lm + L[1:]
    return (problem.dt / 6.0) * simpson.sum(axis=0) + _terminal(problem, x, r)
