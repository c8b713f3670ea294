"""The Riccati pass: R(t) of (15)-(16) backward in time, and the feedback gain G (14).

The pass depends on the plant and the weights only, never on the reference, so one pass serves a
whole batch of references. The scheme (:mod:`lqtjax.core.schemes`) gives the step in element form,
the strategy (:mod:`lqtjax.core.strategies`) runs the recursion
``R_k = J + A' R_{k+1} (I + C R_{k+1})^-1 A`` from ``R_N = D'SD`` (16), sequentially or as an
associative scan. For an infinite horizon R is the constant stabilising solution of the algebraic
Riccati equation, certified by the closed loop's eigenvalues.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

HORIZONS = ("finite", "infinite", "infinite_paper")


class RiccatiSolution(NamedTuple):
    """Output of the Riccati pass on the grid t_k = k dt, k = 0..N.

    Attributes:
        R: ``(N+1, n, n)`` Riccati matrix (15) (discrete: of the difference equation).
        ok: ``()`` bool, False if an infinite-horizon ARE solution failed its certificate
            (closed loop not stable, see :mod:`lqtjax.core.are`); True for a finite horizon.
    """

    R: Array
    ok: Array


def _psd_terminal(R_N: Array, D: Array, S: Array) -> Array:
    """``D'SD + diag(gamma (|D|'|S||D|) 1)``, ``gamma = 2 p eps``: ``R_N`` made PSD in rounding.

    The fallback of :func:`riccati_pass` where the pass from ``D'SD`` overflowed. With a
    rank-deficient S on an unstable plant R is rank deficient in exact arithmetic; the rounding
    of ``D'SD`` (either sign, up to ``gamma (|D|'|S||D|)_ij`` per entry) lands in its null space
    and the plant amplifies a negative part like ``exp(2 lambda t)`` until ``I + C R`` is
    indefinite (seven false rejections of the long fuzz profile: ``Q = 0``, rank-1 S, open-loop
    rate 3/s over 4-20 s). The added diagonal dominates that rounding, so the perturbation is
    positive: the answer is that of a terminal weight within rounding of D'SD, as the sparse
    KKT oracle (which keeps S's rounding-level positive eigenvalues) computes. It is only a
    fallback because it weighs, at rounding level, states the outputs do not see: where the
    plain pass is finite that changes nothing useful and can move ill-conditioned answers.
    """
    gamma = 2 * D.shape[0] * jnp.finfo(D.dtype).eps
    bound = jnp.abs(D).T @ jnp.abs(S) @ jnp.abs(D)
    return R_N + jnp.diag(gamma * bound.sum(axis=1))


def riccati_pass(scheme, model, strategy, n_steps: int, horizon: str) -> RiccatiSolution:
    """The Riccati pass of ``model`` on a grid of ``n_steps + 1`` points.

    Args:
        scheme: a scheme of :mod:`lqtjax.core.schemes`.
        model: its ``Model`` (plant, weights, element).
        strategy: a strategy of :mod:`lqtjax.core.strategies`.
        n_steps: N.
        horizon: ``"finite"`` (R_N = D'SD), ``"infinite"`` or ``"infinite_paper"`` (the ARE).

    Returns:
        ``RiccatiSolution``.
    """
    if horizon == "finite":
        D, S = model.system.D, model.weights.S
        R_N = D.T @ S @ D
        R = strategy.riccati(model.element, R_N, n_steps)  # (15)-(16)
        R = jax.lax.cond(jnp.all(jnp.isfinite(R)), lambda: R, lambda: strategy.riccati(
            model.element, _psd_terminal(R_N, D, S), n_steps))
        ok = jnp.asarray(True)
    else:
        X, ok = scheme.infinite(model)
        R = jnp.broadcast_to(X, (n_steps + 1, *X.shape))
    return RiccatiSolution(R, ok)
