"""The Riccati pass: R(t) of (15)-(16) backward in time, and the feedback gain G (14).

The pass depends on the plant and the weights only, never on the reference, so one pass serves a
whole batch of references. The scheme (:mod:`lqtjax.schemes`) gives the step in element form,
the strategy (:mod:`lqtjax.strategies`) runs the recursion
``R_k = J + A' R_{k+1} (I + C R_{k+1})^-1 A`` from ``R_N = D'SD`` (16), sequentially or as an
associative scan. For an infinite horizon R is the constant stabilising solution of the algebraic
Riccati equation, certified by the closed loop's eigenvalues.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

HORIZONS = ("finite", "infinite", "infinite_paper")


class RiccatiSolution(NamedTuple):
    """Output of the Riccati pass on the grid t_k = k dt, k = 0..N.

    Attributes:
        R: ``(N+1, n, n)`` Riccati matrix (15) (discrete: of the difference equation).
        ok: ``()`` bool, False if an infinite-horizon ARE solution failed its certificate
            (closed loop not stable, see :mod:`lqtjax.are`); True for a finite horizon.
    """

    R: Array
    ok: Array


def riccati_pass(scheme, model, strategy, n_steps: int, horizon: str) -> RiccatiSolution:
    """The Riccati pass of ``model`` on a grid of ``n_steps + 1`` points.

    Args:
        scheme: a scheme of :mod:`lqtjax.schemes`.
        model: its ``Model`` (plant, weights, element).
        strategy: a strategy of :mod:`lqtjax.strategies`.
        n_steps: N.
        horizon: ``"finite"`` (R_N = D'SD), ``"infinite"`` or ``"infinite_paper"`` (the ARE).

    Returns:
        ``RiccatiSolution``.
    """
    if horizon == "finite":
        D, S = model.system.D, model.weights.S
        R = strategy.riccati(model.element, D.T @ S @ D, n_steps)  # (15)-(16)
        ok = jnp.asarray(True)
    else:
        X, ok = scheme.infinite(model)
        R = jnp.broadcast_to(X, (n_steps + 1, *X.shape))
    return RiccatiSolution(R, ok)
