"""The forward pass: the optimal trajectory (19) and the control (13), per reference.

Continuous: x' = (A + B G) x - B P^-1 B' h (19) by RK4, with h between samples from a cubic
Hermite interpolant (its slope from (17)); u = G x - P^-1 B' h (13). Discrete: x_{k+1} =
(Ad + Bd G_k) x_k + Bd F_k h_{k+1}, u_k = G_k x_k + F_k h_{k+1}. Both are the linear recursion
``x_{k+1} = Phi_k x_k + Gam_k [h_k; h_{k+1}; r_k; r_{k+1}]`` built once per Riccati pass.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax._affine import bmv, linear_maps, mm
from lqtjax.riccati import RiccatiSolution, hermite_mid, rk4


class ForwardMaps(NamedTuple):
    """``x_{k+1} = Phi[k] x_k + Gam[k] [h_k; h_{k+1}; r_k; r_{k+1}]``.

    Attributes:
        Phi: ``(N, n, n)``.
        Gam: ``(N, n, 2n + 2p)``.
    """

    Phi: Array
    Gam: Array


def adjoint_slope(system, DQ, G, h, r):
    """dh/dt of (17), ``-(A + B G)' h + D' Q r``, for one time: ``G (m, n)``, ``h (n,)``."""
    A, B, _ = system
    return -(A + B @ G).T @ h + DQ @ r


def _continuous_step(problem, DQ, F):
    system, dt = problem.system, problem.dt
    A, B, _ = system
    n, p = DQ.shape

    def rhs(G, h):  # (19)
        return lambda x: (A + B @ G) @ x + B @ (F @ h)

    def step(gains, x, hr):
        G0, Gm, G1 = gains
        h0, h1, r0, r1 = hr[:n], hr[n:2 * n], hr[2 * n:2 * n + p], hr[2 * n + p:]
        dh0 = adjoint_slope(system, DQ, G0, h0, r0)
        dh1 = adjoint_slope(system, DQ, G1, h1, r1)
        hm = hermite_mid(h0, h1, dh0, dh1, dt)
        return rk4(rhs(G0, h0), rhs(Gm, hm), rhs(G1, h1), x, dt)

    return step


def _discrete_step(problem, DQ):
    Ad, Bd = problem.discrete
    n = DQ.shape[0]

    def step(gains, x, hr):
        G0, F0 = gains
        return (Ad + Bd @ G0) @ x + Bd @ (F0 @ hr[n:2 * n])

    return step


def forward_maps(problem, ric: RiccatiSolution) -> ForwardMaps:
    """Build the ``ForwardMaps`` of one Riccati pass (shared by every reference)."""
    DQ = problem.system.D.T @ problem.weights.Q
    n, p = DQ.shape
    if problem.method == "continuous":
        step = _continuous_step(problem, DQ, ric.F[0])
        gains = (ric.G[:-1], ric.G_mid, ric.G[1:])
    else:
        step = _discrete_step(problem, DQ)
        gains = (ric.G[:-1], ric.F[:-1])
    Phi, Gam = linear_maps(step, gains, (n, 2 * n + 2 * p), DQ.dtype)
    return ForwardMaps(Phi, Gam)


def control(method: str, ric: RiccatiSolution, x: Array, h: Array) -> Array:
    """The optimal control (13) from state and adjoint (batch-last).

    Args:
        method: ``"continuous"`` (``u_k = G_k x_k + F h_k``) or ``"discrete"``
            (``u_k = G_k x_k + F_k h_{k+1}``, ``u_N = u_{N-1}``).
        ric: the Riccati pass.
        x, h: ``(N+1, n, B)``.

    Returns:
        ``(N+1, m, B)``.
    """
    if method == "continuous":
        return bmv(ric.G, x) + bmv(ric.F, h)  # (13)
    u = bmv(ric.G[:-1], x[:-1]) + bmv(ric.F[:-1], h[1:])
    return jnp.concatenate([u, u[-1:]], axis=0)


def forward_pass(maps: ForwardMaps, h: Array, reference: Array, x0: Array) -> Array:
    """Run the optimal trajectory (19) forward for a batch of references (batch-last).

    Args:
        maps: ``ForwardMaps`` of the problem.
        h: ``(N+1, n, B)`` adjoints.
        reference: ``(N+1, p, B)``.
        x0: ``(n, B)`` initial states.

    Returns:
        ``(N+1, n, B)`` states.
    """
    hr = jnp.concatenate([h[:-1], h[1:], reference[:-1], reference[1:]], axis=1)
    d = bmv(maps.Gam, hr)

    def step(x, xs):
        Phi, d_k = xs
        x_next = mm(Phi, x) + d_k
        return x_next, x_next

    _, x_tail = jax.lax.scan(step, x0, (maps.Phi, d))
    return jnp.concatenate([x0[None], x_tail], axis=0)
