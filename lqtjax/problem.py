"""The tracking problem as the passes see it: plant, weights, grid step and the chosen method."""

from __future__ import annotations

from typing import NamedTuple

from jax import Array

from lqtjax.discretize import zoh
from lqtjax.systems import LinearSystem
from lqtjax.weights import Weights


class Problem(NamedTuple):
    """Everything the Riccati, adjoint and forward passes share.

    Built inside ``lqt.solve``'s trace; ``dt``, ``method`` and ``horizon`` are static Python
    values, the rest are arrays.

    Attributes:
        system: ``LinearSystem`` ``A (n, n)``, ``B (n, m)``, ``D (p, n)``.
        weights: ``Weights`` of full matrices ``Q (p, p)``, ``P (m, m)``, ``S (p, p)``.
        discrete: ``(Ad (n, n), Bd (n, m))``, the zero-order-hold plant (``method="discrete"``),
            else ``None``.
        dt: grid step [s].
        method: ``"continuous"`` or ``"discrete"``.
        horizon: ``"finite"`` or ``"infinite"``.
    """

    system: LinearSystem
    weights: Weights
    discrete: tuple[Array, Array] | None
    dt: float
    method: str
    horizon: str


def make_problem(system, weights, dt, method, horizon) -> Problem:
    """Assemble a ``Problem``, discretising the plant once when the method needs it."""
    discrete = zoh(system.A, system.B, dt) if method == "discrete" else None
    return Problem(system, weights, discrete, dt, method, horizon)
