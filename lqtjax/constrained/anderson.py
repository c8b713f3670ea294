"""Anderson acceleration (type II, safeguarded) of a fixed-point iteration ``ξ <- F(ξ)``, for
the ADMM of :mod:`lqtjax.constrained.admm` (as in SCS 3, O'Donoghue 2021; Zhang, O'Donoghue &
Boyd, SIAM J. Optim. 2020).

With ``g = F(ξ) - ξ`` and the last ``mem`` differences ``s_i = ξ_{i+1} - ξ_i``,
``y_i = g_{i+1} - g_i`` (rows of ``S``, ``Y``), the next point is
``F(ξ) - (S + Y)' γ`` with ``γ = argmin |g - Y' γ|`` (a ``mem x mem`` regularised solve; the
Gram matrix ``Y Y'`` is updated one row a step). The safeguard: an accelerated point whose
residual ``|g|`` is larger than the last accepted point's is discarded (with the memory), and
the plain successor of that last point taken.
Everything is per path (``vmap`` outside); one step costs about ``3 mem d`` flops.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class Memory(NamedTuple):
    """The acceleration's state for one path: ``S, Y (mem, d)``, ``G (mem, mem) = Y Y'``, the
    last point ``xi (d,)`` and its residual ``g (d,)``, ``pairs ()`` int differences stored,
    ``fresh ()`` bool: no last point yet."""

    S: Array
    Y: Array
    G: Array
    xi: Array
    g: Array
    pairs: Array
    fresh: Array
    plain: Array


def empty(mem: int, d: int, dtype) -> Memory:
    """A memory with no history."""
    z = jnp.zeros((mem, d), dtype)
    return Memory(z, z, jnp.zeros((mem, mem), dtype), jnp.zeros((d,), dtype),
                  jnp.zeros((d,), dtype), jnp.zeros((), jnp.int32), jnp.ones((), bool),
                  jnp.ones((), bool))


def reset(m: Memory) -> Memory:
    """Drop the history (e.g. when the map F changes)."""
    return m._replace(pairs=jnp.zeros_like(m.pairs), fresh=jnp.ones_like(m.fresh))


def step(m: Memory, xi: Array, f: Array, weight: Array | None = None, growth: float = 1.0
         ) -> tuple[Array, Memory]:
    """The accelerated successor of ``xi (d,)`` given ``f = F(xi) (d,)``; returns it and the
    updated memory.

    Safeguard: the fixed-point residual of an averaged map (the plain ADMM / Douglas-Rachford
    iteration) never grows, so a point whose residual ``|F(xi) - xi|`` exceeds ``growth`` times
    the last accepted one's was a bad extrapolation: it is discarded, the memory dropped, and
    the plain successor of the last accepted point taken instead. ``weight (d,)``: the norm's
    weights (the ADMM's ρ: its iteration is averaged in the ρ-weighted norm); a plain point is
    never rejected, so the iteration always moves on.
    """
    mem = m.S.shape[0]
    g = f - xi
    w = jnp.ones_like(g) if weight is None else weight
    grew = ~m.fresh & ~m.plain & ~(jnp.sum(w * g * g) <= growth**2 * jnp.sum(w * m.g * m.g))
    keep = ~m.fresh & ~grew
    pos = m.pairs % mem
    s_new, y_new = xi - m.xi, g - m.g
    S = jnp.where(keep, m.S.at[pos].set(s_new), m.S)
    Y = jnp.where(keep, m.Y.at[pos].set(y_new), m.Y)
    row = Y @ y_new
    G = jnp.where(keep, m.G.at[pos, :].set(row).at[:, pos].set(row), m.G)
    pairs = jnp.where(grew, 0, jnp.where(keep, m.pairs + 1, m.pairs))
    valid = jnp.arange(mem) < jnp.minimum(pairs, mem)
    both = valid[:, None] & valid[None, :]
    scale = jnp.max(jnp.where(valid, jnp.diagonal(G), 0.0), initial=0.0)
    reg = jnp.sqrt(jnp.finfo(g.dtype).eps) * scale + jnp.finfo(g.dtype).tiny
    Gm = jnp.where(both, G, 0.0) + jnp.diag(jnp.where(valid, reg, 1.0))
    gamma = jnp.linalg.solve(Gm, jnp.where(valid, Y @ g, 0.0))
    accel = f - (S + Y).T @ gamma
    use = jnp.all(jnp.isfinite(accel)) & (pairs > 0) & ~grew
    # a rejected point: back to the last accepted one, which stays the memory's point
    nxt = jnp.where(use, accel, jnp.where(grew, m.xi + m.g, f))
    new = Memory(S, Y, G, jnp.where(grew, m.xi, xi), jnp.where(grew, m.g, g), pairs,
                 jnp.zeros((), bool), ~use)
    return nxt, new
