"""The constrained problem's data: limits, settings, warm starts, results and status codes."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from jax import Array
from jax.typing import ArrayLike

SOLVED, MAX_ITER, PRIMAL_INFEASIBLE, NON_FINITE = 0, 1, 2, 3
STATUS_NAMES = {SOLVED: "solved", MAX_ITER: "max_iter reached", PRIMAL_INFEASIBLE:
                "primal infeasible (certificate)", NON_FINITE: "non-finite iterate"}
FEASIBLE_VIOLATION = 1e-3  # relative bound violation under which a path is called feasible


class Limits(NamedTuple):
    """Box limits ``lower <= Cx x_k + Cu u_k <= upper`` at every step (rows with ``Cu = 0``
    also at ``k = N``). Infinite bounds are allowed (an open side).

    The rows ``Cx, Cu`` are constant; the bounds may vary in time and per path: ``(c,)`` (the
    same at every step), ``(K, c)`` or ``(..., K, c)`` with ``K = N`` or ``N + 1`` sample
    bounds (leading axes broadcast against the batch of references). Step ``k < N`` takes
    bound ``k``; the rows with ``Cu = 0`` at ``k = N`` take the last one (``N`` if given, else
    ``N - 1``). Time-varying bounds enter only the projection step of the ADMM, so the one
    Riccati factorisation is still shared; the rows are scaled by their largest finite
    ``|bound|`` over time and paths (``violation`` is relative to that scale).

    Attributes:
        Cx: ``(c, n)``.
        Cu: ``(c, m)``.
        lower: ``(c,)``, ``(K, c)`` or ``(..., K, c)``.
        upper: same shapes as ``lower`` (or broadcastable to them).
    """

    Cx: Array
    Cu: Array
    lower: Array
    upper: Array


class Terminal(NamedTuple):
    """Terminal rows ``lower <= C x_N - target <= upper``.

    Attributes:
        C: ``(t, n)``.
        target: ``(..., t)`` per path (broadcast against the batch of references).
        lower: ``(t,)``.
        upper: ``(t,)``.
    """

    C: Array
    target: Array
    lower: Array
    upper: Array


class Settings(NamedTuple):
    """ADMM settings (static: a change compiles anew).

    Attributes:
        rho: ADMM step, relative: row i gets ``rho / (a_i' H^-1 a_i)``
            (:func:`row_curvatures`); fixed, so the factorisation is shared.
        rho_terminal: factor on ρ for the terminal rows.
        alpha: over-relaxation in (0, 2).
        eps_abs, eps_rel: OSQP stopping tolerances: primal in bound-scaled units (bounds are
            ±1); dual relative to the largest term of the reduced gradient (both add).
        eps_pinf: tolerance of the primal infeasibility certificate.
        max_iter: iteration limit.
        check_every: iterations between residual checks.
        unrolled: ``lax.scan`` of ``max_iter`` iterations (differentiable) instead of a
            ``lax.while_loop``.
    """

    rho: float = 10.0
    rho_terminal: float = 30.0
    alpha: float = 1.6
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    eps_pinf: float = 1e-5
    max_iter: int = 10000
    check_every: int = 10
    unrolled: bool = False


DEFAULT_SETTINGS = Settings()


class WarmStart(NamedTuple):
    """ADMM splitting variables; pass ``sol.warm`` back to warm-start a nearby problem.

    Attributes:
        z: ``(..., N, c)`` stage rows (scaled). y: ``(..., N, c)`` their multipliers (scaled).
        zN: ``(..., c_N)`` final rows. yN: ``(..., c_N)``.
    """

    z: Array
    y: Array
    zN: Array
    yN: Array


class ConstrainedSolution(NamedTuple):
    """Result of :func:`solve_constrained` (leading ``...`` = the batch of references).

    Attributes:
        x: ``(..., N+1, n)`` states. u: ``(..., N+1, m)`` controls, ``u_N = u_{N-1}``.
        y: ``(..., N+1, p)`` outputs ``D x``.
        iterations: ``(...,)`` ADMM iterations run.
        primal_residual, dual_residual: ``(...,)`` OSQP residuals at the end (scaled units).
        violation: ``(...,)`` largest bound violation, relative to the bound.
        feasible: ``(...,)`` bool: converged and ``violation <= FEASIBLE_VIOLATION``.
        status: ``(...,)`` int: ``SOLVED``, ``MAX_ITER``, ``PRIMAL_INFEASIBLE``, ``NON_FINITE``.
        warm: ``WarmStart`` for the next solve.
        scale: ``(...,)`` time-scaling factor applied (1 unless from :func:`time_scale`); the
            samples are ``scale * dt`` apart.
    """

    x: Array
    u: Array
    y: Array
    iterations: Array
    primal_residual: Array
    dual_residual: Array
    violation: Array
    feasible: Array
    status: Array
    warm: WarmStart
    scale: Array


def status_messages(status: ArrayLike, names: dict[int, str] = STATUS_NAMES) -> list[str]:
    """Readable names (``names``: code -> name) of the distinct status codes in ``status``."""
    return [names[int(s)] for s in np.unique(np.asarray(status))]
