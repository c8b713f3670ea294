"""The adjoint pass: h(t) of (17)-(18) backward in time, one per reference.

Continuous: dh/dt = -(A + B G)' h + D' Q r (17), h(t_f) = -D' S r(t_f) (18), integrated by RK4 with
r a straight line between samples. Discrete: h_k = (Ad + Bd G_k)' h_{k+1} - dt D' Q r_k,
h_N = -D' S r_N. For ``horizon="infinite"``, h(t_f) = 0. Both are the linear recursion
``h_k = Phi_k h_{k+1} + Gam_k [r_k; r_{k+1}]`` whose matrices are built once per Riccati pass
(and shared by every reference of a batch).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax._affine import bmv, linear_maps, mm
from lqtjax.riccati import RiccatiSolution, rk4


class AdjointMaps(NamedTuple):
    """``h_k = Phi[k] h_{k+1} + Gam[k] [r_k; r_{k+1}]``, ``h_N = terminal r_N``.

    Attributes:
        Phi: ``(N, n, n)``.
        Gam: ``(N, n, 2p)``.
        terminal: ``(n, p)``: ``-D' S`` for a finite horizon, zero for an infinite one.
    """

    Phi: Array
    Gam: Array
    terminal: Array


def _continuous_step(problem, DQ):
    A, B, _ = problem.system
    p = DQ.shape[1]

    def rhs(G, r):  # dh/dtau = -dh/dt of (17), tau = t_f - t
        return lambda h: (A + B @ G).T @ h - DQ @ r

    def step(gains, h_next, rr):
        G0, Gm, G1 = gains
        r0, r1 = rr[:p], rr[p:]
        return rk4(rhs(G1, r1), rhs(Gm, 0.5 * (r0 + r1)), rhs(G0, r0), h_next, problem.dt)

    return step


def _discrete_step(problem, DQ):
    Ad, Bd = problem.discrete
    p = DQ.shape[1]

    def step(gains, h_next, rr):
        G0 = gains[0]
        return (Ad + Bd @ G0).T @ h_next - problem.dt * DQ @ rr[:p]

    return step


def adjoint_maps(problem, ric: RiccatiSolution) -> AdjointMaps:
    """Build the ``AdjointMaps`` of one Riccati pass (shared by every reference)."""
    D, W = problem.system.D, problem.weights
    DQ = D.T @ W.Q  # (n, p)
    n, p = DQ.shape
    make = _continuous_step if problem.method == "continuous" else _discrete_step
    gains = (ric.G[:-1], ric.G_mid, ric.G[1:])
    Phi, Gam = linear_maps(make(problem, DQ), gains, (n, 2 * p), DQ.dtype)
    terminal = -D.T @ W.S if problem.horizon == "finite" else jnp.zeros_like(DQ)  # (18)
    return AdjointMaps(Phi, Gam, terminal)


def adjoint_pass(maps: AdjointMaps, reference: Array) -> Array:
    """Run the adjoint backward for a batch of references (batch-last layout).

    Args:
        maps: ``AdjointMaps`` of the problem.
        reference: ``(N+1, p, B)`` samples r_k.

    Returns:
        ``(N+1, n, B)`` adjoint h_k.
    """
    rr = jnp.concatenate([reference[:-1], reference[1:]], axis=1)  # (N, 2p, B)
    c = bmv(maps.Gam, rr)
    h_final = maps.terminal @ reference[-1]

    def step(h_next, xs):
        Phi, c_k = xs
        h = mm(Phi, h_next) + c_k
        return h, h

    _, h_head = jax.lax.scan(step, h_final, (maps.Phi, c), reverse=True)
    return jnp.concatenate([h_head, h_final[None]], axis=0)
