"""The result of a solve: :class:`Solution`, its status bits and the helpers that read them."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

OUTPUTS = ("x", "u", "y", "h", "G", "R", "cost")

# Bits of ``Solution.status`` (0: every check passed).
STATUS_REFERENCE_NONFINITE = 1  # this reference holds NaN/inf
STATUS_ARE_UNCERTIFIED = 2  # infinite horizon: the ARE solution does not stabilise the loop
STATUS_RESULT_NONFINITE = 4  # the solve overflowed (too stiff for the dtype)
STATUS_X0_NONFINITE = 8  # this reference's x0 holds NaN/inf
STATUS_MODEL_NONFINITE = 16  # the system or the weights hold NaN/inf
STATUS_WEIGHTS_INVALID = 32  # P not positive definite, or Q or S not positive semidefinite
STATUS_MESSAGES = {
    STATUS_REFERENCE_NONFINITE: "reference contains NaN or inf",
    STATUS_X0_NONFINITE: "x0 contains NaN or inf",
    STATUS_MODEL_NONFINITE: "the system or the weights contain NaN or inf",
    STATUS_WEIGHTS_INVALID: (
        "the weights are invalid: P must be symmetric positive definite, Q and S symmetric "
        "positive semidefinite (lqtjax.core.validation.weight_diagnostics)"),
    STATUS_ARE_UNCERTIFIED: (
        "horizon='infinite': the algebraic Riccati solution failed its certificate (the closed "
        "loop is not stable): the plant is not stabilisable or an unstable mode is not observed "
        "through Q, or the problem is too ill-conditioned for the dtype; use horizon='finite', "
        "weight the unobserved output, or solve in float64"),
    STATUS_RESULT_NONFINITE: (
        "the solve produced non-finite values: the weights or the plant are too stiff for this "
        "dt or overflow the dtype; reduce dt, rescale the problem or solve in float64"),
}


class Solution(NamedTuple):
    """The optimal tracking solution on the grid t_k = k dt, k = 0..N.

    ``...`` is the batch shape of the reference. R and G do not depend on the reference and
    carry no batch axes. A field not asked for in ``solve(..., outputs=...)`` is ``None``.

    Attributes:
        t: ``(N+1,)`` times [s].
        x: ``(..., N+1, n)`` optimal trajectory (19).
        u: ``(..., N+1, m)`` optimal control (13). Discrete: ``u[..., N, :]`` repeats
            ``u[..., N-1, :]`` (the last held control; it does not enter the cost).
        y: ``(..., N+1, p)`` output D x.
        h: ``(..., N+1, n)`` adjoint (17)-(18).
        G: ``(N+1, m, n)`` feedback gains (14). Discrete: ``G[N]`` repeats ``G[N-1]``.
        R: ``(N+1, n, n)`` Riccati solution (15)-(16).
        cost: ``(...)`` the index J of (12) (discrete: J_d), per reference.
        status: ``(...)`` int32 per reference, 0 when every check passed, else an OR of the
            ``STATUS_*`` bits of :mod:`lqtjax.solve` (:func:`check` explains them). Computed on
            the device in the same compiled call, so it is there under ``jit`` too.
    """

    t: Array
    x: Array | None
    u: Array | None
    y: Array | None
    h: Array | None
    G: Array | None
    R: Array | None
    cost: Array | None
    status: Array | None = None


def feedforward(sol: Solution) -> Array:
    """The feedforward part of the control, ``u - G x``: ``(..., N+1, m)``.

    With it the optimal control is the time-varying affine state feedback
    ``u_k = G_k x_k + f_k``, which is how a controller applies the solution to a real plant.
    """
    return sol.u - jnp.einsum("kmn,...kn->...km", sol.G, sol.x)


def status_messages(status) -> list[str]:
    """The messages of the bits set in ``status`` (an int or an int array, OR-ed over it)."""
    code = int(np.bitwise_or.reduce(np.asarray(status, np.int64).ravel(), initial=0))
    return [msg for bit, msg in STATUS_MESSAGES.items() if code & bit]


def check(sol: Solution) -> Solution:
    """Raise ``ValueError`` if ``sol.status`` flags a failed check; return ``sol`` otherwise.

    Takes a :class:`Solution` (``lqt.solve``, ``lqt.solve_plan``) or a ``TVSolution``
    (``lqt.solve_tv``); the message names the function that made it.

    For use after a solve under the caller's ``jax.jit`` (where ``solve`` cannot raise)::

        sol = lqt.check(jax.jit(my_fn)(...))

    Raises:
        ValueError: listing every failed check, and how many references are affected.
    """
    status = np.asarray(sol.status)
    bad = int(np.count_nonzero(status))
    if bad:
        msgs = "; ".join(status_messages(status))
        where = "lqtjax.solve_tv" if type(sol).__name__ == "TVSolution" else "lqtjax.solve"
        raise ValueError(f"{where}: {bad} of {status.size} references failed: {msgs}")
    return sol
