"""Per-step matrices of the adjoint (17) and trajectory (19) recursions, for any scheme.

With the step in element form (:mod:`lqtjax.core.schemes`) and ``λ = R x + h``, eliminating ``λ``
from ``x_{k+1} = A x_k - C λ_{k+1} + b_k`` and ``λ_k = J x_k + A' λ_{k+1} - η_k`` gives, with
``W_k = I + C R_{k+1}``:

    x_{k+1} = Phi_k x_k + W_k^-1 (b_k - C h_{k+1}),       Phi_k = W_k^-1 A        (19)
    h_k     = Phi_k' h_{k+1} + Phi_k' R_{k+1} b_k - η_k                          (17)

These matrices do not depend on the reference: they are built once and shared by the batch, and
the passes apply them to ``[r_k; r_{k+1}]`` and ``h_{k+1}`` per reference.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class StepMaps(NamedTuple):
    """The recursions' matrices, ``K = N`` steps (or ``K = 1`` when constant in time).

    Attributes:
        Phi: ``(K, n, n)`` forward closed-loop transition; the adjoint's is ``Phi'``.
        adj_r: ``(K, n, 2p)`` adjoint forcing: ``c_k = adj_r[k] [r_k; r_{k+1}]``.
        fwd_h: ``(K, n, n)`` trajectory forcing from ``h_{k+1}``.
        fwd_r: ``(K, n, 2p)`` trajectory forcing from ``[r_k; r_{k+1}]``.
    """

    Phi: Array
    adj_r: Array
    fwd_h: Array
    fwd_r: Array


def step_maps(element, R_next: Array) -> StepMaps:
    """Build the ``StepMaps`` from the element and ``R_{k+1}``, ``(K, n, n)``.

    ``W^-1 = I - Lc S^-1 Lc' R`` and ``W^-1 C = Lc S^-1 Lc'`` with ``S = I + Lc' R Lc``
    (a symmetric solve, ``S >= I``).
    """
    A, Lc = element.A, element.Lc
    q = Lc.shape[1]
    RL = R_next @ Lc  # (K, n, q)
    S = jnp.eye(q, dtype=Lc.dtype) + Lc.T @ RL
    TU = jnp.linalg.solve(S, jnp.concatenate(
        [jnp.swapaxes(RL, -1, -2), jnp.broadcast_to(Lc.T, RL.shape[:-2] + Lc.T.shape)], -1))
    T, U = TU[..., :A.shape[0]], TU[..., A.shape[0]:]  # S^-1 Lc' R and S^-1 Lc'

    def w_inv(M):  # W^-1 M for a constant M
        return M - Lc @ (T @ M)

    Phi = w_inv(A)
    fwd_h = -Lc @ U  # W^-1 C = Lc S^-1 Lc': no cancellation when R is huge
    fwd_r = w_inv(element.Bb)
    adj_r = jnp.swapaxes(Phi, -1, -2) @ (R_next @ element.Bb) - element.Eta
    return StepMaps(Phi, adj_r, fwd_h, fwd_r)


def broadcast_maps(maps: StepMaps, n_steps: int) -> StepMaps:
    """Maps constant in time (``K = 1``) as ``K = N`` (a broadcast, no copy under jit)."""
    return StepMaps(*(jnp.broadcast_to(M, (n_steps, *M.shape[1:])) for M in maps))
