"""The adjoint pass: h(t) of (17)-(18) backward in time, one per reference.

``h_k = Phi_k' h_{k+1} + c_k`` with the step matrices of :mod:`lqtjax.maps`, from the terminal
condition: ``h_N = -D' S r_N`` (18) for a finite horizon; for ``horizon="infinite"`` the
adjoint's steady state for the reference held at ``r_N`` (so that a held reference is tracked to
the end); for ``horizon="infinite_paper"`` the paper's ``h(t_f) = 0`` (43).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lqtjax._affine import bmv, mv


def terminal_adjoint(scheme, model, X: Array, r_final: Array, horizon: str) -> Array:
    """``h_N``, ``(n, B)``, for ``r_final (p, B)``; ``X`` the ARE solution (infinite horizons)."""
    D, S = model.system.D, model.weights.S
    if horizon == "finite":
        return -mv(D.T @ S, r_final)  # (18)
    if horizon == "infinite":
        return scheme.steady_adjoint(model, X, r_final)
    return jnp.zeros((D.shape[1], r_final.shape[-1]), r_final.dtype)  # (43)


def adjoint_pass(strategy, maps, reference: Array, h_final: Array) -> Array:
    """Run (17) backward for a batch of references (batch-last layout).

    Args:
        strategy: a strategy of :mod:`lqtjax.strategies`.
        maps: ``StepMaps`` with ``K = N``.
        reference: ``(N+1, p, B)`` samples r_k.
        h_final: ``(n, B)``.

    Returns:
        ``(N+1, n, B)`` adjoint h_k.
    """
    rr = jnp.concatenate([reference[:-1], reference[1:]], axis=1)  # (N, 2p, B)
    c = bmv(maps.adj_r, rr)
    return strategy.backward(jnp.swapaxes(maps.Phi, -1, -2), c, h_final)
