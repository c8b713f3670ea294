"""The adjoint pass: h(t) of (17)-(18) backward in time, one per reference.

``h_k = Phi_k' h_{k+1} + c_k`` with the step matrices of :mod:`lqtjax.core.step_maps`, from the
terminal
condition: ``h_N = -D' S r_N`` (18) for a finite horizon; for ``horizon="infinite"`` the
adjoint's steady state for the reference held at ``r_N`` (so that a held reference is tracked to
the end); for ``horizon="infinite_paper"`` the paper's ``h(t_f) = 0`` (43).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lqtjax.core.linalg import bmv, mv
from lqtjax.core.numerics import psd_factor


def terminal_adjoint(scheme, model, X: Array, r_final: Array, horizon: str) -> Array:
    """``h_N``, ``(n, B)``, for ``r_final (p, B)``; ``X`` the ARE solution (infinite horizons)."""
    D, S = model.system.D, model.weights.S
    if horizon == "finite":
        return -mv(D.T @ S, r_final)  # (18)
    if horizon == "infinite":
        return scheme.steady_adjoint(model, X, r_final)
    return jnp.zeros((D.shape[1], r_final.shape[-1]), r_final.dtype)  # (43)


def terminal_step(model, reference: Array) -> Array:
    """``h_{N-1}`` of a finite horizon without cancellation: ``(n, B)``.

    ``h_{N-1} = Phi' (h_N + R_N b_{N-1}) - eta_{N-1}`` with ``R_N = D'SD``, ``h_N = -D'S r_N``:
    for a stiff terminal weight ``Phi = (I + C R_N)^-1 A`` is tiny and ``h_N`` huge, and
    ``Phi`` formed as ``A - Lc (...) A`` carries a relative error of ``eps ||C R_N||`` (1e-7 at
    S = 5e10 on a long-profile draw: every h_k, and so the last control, 1e-7 off; the
    continuous scheme had the same loss in its costate). With ``S = L L'`` and
    ``Y = L' D Lc`` (push-through), ``Phi' (h_N + R_N b) = -A' D' L (I + Y Y')^-1 L'
    (r_N - D b)``: one solve of a symmetric matrix ``>= I``, no difference of large terms.
    """
    el, D = model.element, model.system.D
    p = D.shape[0]
    L = psd_factor(model.weights.S)  # (p, p)
    Y = L.T @ D @ el.Lc  # (p, q)
    rr = jnp.concatenate([reference[-2], reference[-1]], axis=0)  # (2p, B)
    e = reference[-1] - D @ (el.Bb @ rr)  # r_N - D b_{N-1}, (p, B)
    M = jnp.eye(p, dtype=Y.dtype) + Y @ Y.T
    # the (p, p) inverse is shared; applied by a product, which a batch-sharded e keeps
    # sharded (a solve with a sharded right-hand side made XLA all-gather it)
    Minv = jnp.linalg.solve(0.5 * (M + M.T), jnp.eye(p, dtype=M.dtype))
    w = L @ (Minv @ (L.T @ e))  # (p, B)
    return -el.A.T @ (D.T @ w) - el.Eta @ rr


def adjoint_pass(strategy, maps, reference: Array, h_final: Array, h_prev: Array | None = None
                 ) -> Array:
    """Run (17) backward for a batch of references (batch-last layout).

    Args:
        strategy: a strategy of :mod:`lqtjax.core.strategies`.
        maps: ``StepMaps`` with ``K = N``.
        reference: ``(N+1, p, B)`` samples r_k.
        h_final: ``(n, B)``.
        h_prev: optional ``(n, B)`` ``h_{N-1}`` computed apart (:func:`terminal_step`); the
            pass then starts from it.

    Returns:
        ``(N+1, n, B)`` adjoint h_k.
    """
    rr = jnp.concatenate([reference[:-1], reference[1:]], axis=1)  # (N, 2p, B)
    c = bmv(maps.adj_r, rr)
    PhiT = jnp.swapaxes(maps.Phi, -1, -2)
    if h_prev is None:
        return strategy.backward(PhiT, c, h_final)
    # h_{N-1} = Phi' 0 + h_prev: the same pass (one compiled shape), then h_N put back
    h = strategy.backward(PhiT, c.at[-1].set(h_prev), jnp.zeros_like(h_final))
    return h.at[-1].set(h_final)
