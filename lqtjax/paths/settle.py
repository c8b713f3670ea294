"""Trajectories that end at rest: a settle window after the last waypoint, and where to cut.

A tracking solve that stops at the path's last waypoint stops the robot moving, off the
waypoint (the closed loop lags the reference). Holding the last waypoint for a *settle window*
lets the closed loop come to rest there; the trajectory is then cut at the first sample from
which it stays at rest to the end of the window.

**At rest** on the last waypoint ``w`` of a path whose waypoints span ``L`` (the largest
``max - min`` over the axes; where the path does not move, ``1e-3`` of its largest
coordinate, or ``1e-9``), on every axis:

===================  ===============  ============================================
quantity             tolerance        (``TOLERANCES``)
===================  ===============  ============================================
``|y - w|``          ``1e-3 L``       position on the waypoint
``|y'|``             ``1e-3 L/s``     speed: at most ``1e-3 L`` of drift in 1 s
``|y''|``            ``1e-2 L/s^2``   acceleration: the speed tolerance in 0.1 s
``|y'''|``           ``1e-1 L/s^3``   jerk: the acceleration tolerance in 0.1 s
===================  ===============  ============================================

Which derivatives are checked is the caller's choice (:func:`at_rest` takes them;
:func:`output_derivatives` reads them from the state). ``lqtjax generate`` checks every state
derivative of the double integrator (speed, acceleration) and of the triple integrator (and
jerk); of the hydraulic servo its states ``q, q', q''`` (position, speed, acceleration: its
jerk follows the valve command through ``omega_h^2``); of a plant file the output's speed and
acceleration (:mod:`lqtjax.cli.rest`).

**The window** (:func:`settle_window`): ``SETTLE_FACTOR / sigma`` with ``sigma`` the slowest
decay rate ``min |Re lambda|`` of the infinite-horizon LQ closed loop (the stable eigenvalues
of the Hamiltonian matrix ``[[A, -B P^-1 B'], [-D'QD, -A']]``): ``e^-15 = 3e-7`` of the slowest
mode is left at its end. A path needs about ``ln(its speed, acceleration... at its last
waypoint / their tolerances)`` time constants: measured (``lqtjax generate``, float32) 5-6 for
the triple integrator, 6-7 for the double integrator and 8-9 for the hydraulic servo, whose
accelerations at the end of a path are large; 15 leaves a margin of 6 or more. At most
``MAX_WINDOW`` seconds (a mode that the weights do not reach, ``sigma = 0``). Everything here
is NumPy on the host, in float64.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

TOLERANCES = (1e-3, 1e-3, 1e-2, 1e-1)  # position [L], speed [L/s], acceleration, jerk [L/s^k]
SETTLE_FACTOR = 15.0  # the window: this many time constants of the slowest closed-loop mode
MAX_WINDOW = 60.0  # [s]
_STILL = 1e-3  # a path that does not move: L is this fraction of its largest coordinate
_FLOOR = 1e-9  # ... or this, where all its coordinates are 0


def slowest_decay(system, q, p) -> float:
    """The slowest decay rate ``sigma = min |Re lambda|`` [1/s] of the infinite-horizon LQ
    closed loop ``A + B G`` of ``system`` under output weight ``Q = diag(q)`` and control
    weight ``P = diag(p)`` (or matrices): the stable half of the Hamiltonian's eigenvalues.

    Args:
        system: ``(A (n, n), B (n, m), D (p, n))``.
        q: ``(p,)`` or ``(p, p)``; p: ``(m,)`` or ``(m, m)``.

    Returns:
        ``sigma >= 0``; 0 where a mode is neither controlled nor weighted.
    """
    A, B, D = (np.asarray(a, np.float64) for a in system)
    Q, P = (np.diag(a) if np.ndim(a) == 1 else np.asarray(a, np.float64)
            for a in (np.asarray(q, np.float64), np.asarray(p, np.float64)))
    H = np.block([[A, -B @ np.linalg.solve(P, B.T)], [-D.T @ Q @ D, -A.T]])
    decay = -np.linalg.eigvals(H).real
    stable = np.sort(decay)[-A.shape[0]:]  # the n largest: the closed loop's
    return float(max(stable.min(), 0.0))


def settle_window(system, q, p, *, factor: float = SETTLE_FACTOR,
                  max_window: float = MAX_WINDOW) -> float:
    """``factor / sigma`` seconds (:func:`slowest_decay`), at most ``max_window``."""
    sigma = slowest_decay(system, q, p)
    return float(min(factor / sigma, max_window)) if sigma > 0 else float(max_window)


def scale(points) -> np.ndarray:
    """``L`` of a path's waypoints ``(..., W, p)``: the largest ``max - min`` over the axes;
    where that is 0, ``1e-3`` of the largest ``|coordinate|`` (``1e-9`` if that is 0 too).

    Returns:
        ``(...)`` float64 (a 0-d array for one path).
    """
    w = np.asarray(points, np.float64)
    extent = (w.max(axis=-2) - w.min(axis=-2)).max(axis=-1)
    still = np.maximum(_STILL * np.abs(w).max(axis=(-2, -1)), _FLOOR)
    return np.where(extent > 0, extent, still)


def output_derivatives(system, x, u, order: int) -> list[np.ndarray]:
    """``y^(j) = D A^(j-1) (A x + B u)``, ``j = 1..order``, at the samples.

    Exact for a chain plant of ``order`` states per axis (``D A^i B = 0`` for ``i < order -
    1``): then ``y^(j)`` for ``j < order`` is ``D A^j x`` and ``y^(order)`` holds the input.

    Args:
        system: ``(A, B, D)``. x: ``(..., K, n)``. u: ``(..., K, m)``. order: ``>= 1``.

    Returns:
        ``order`` arrays ``(..., K, p)``.
    """
    A, B, D = (np.asarray(a, np.float64) for a in system)
    xd = np.einsum("ij,...j->...i", A, x) + np.einsum("ij,...j->...i", B, u)
    out, M = [], D
    for _ in range(order):
        out.append(np.einsum("ij,...j->...i", M, xd))
        M = M @ A
    return out


class Rest(NamedTuple):
    """Where each path's trajectory comes to rest (:func:`at_rest`).

    Attributes:
        length: ``(B,)`` samples to export: up to and including the first sample from which
            the path stays at rest, and at least its own ``length``; all samples if it never
            does.
        settle_time: ``(B,)`` seconds from the path's arrival at its last waypoint (the first
            sample from which the reference stays there: the path's end, or where a dwell or
            hold at the end begins) to the first sample at rest, ``>= 0``; ``nan`` where it
            does not settle.
        settled: ``(B,)`` bool.
        worst: ``(B, 1 + d)`` at the last sample: ``|y - w|, |y'|, ...`` (max over the axes),
            each divided by its tolerance (``<= 1`` at rest).
    """

    length: np.ndarray
    settle_time: np.ndarray
    settled: np.ndarray
    worst: np.ndarray


def _from_here_on(ok: np.ndarray) -> np.ndarray:
    """``ok (B, K)`` -> whether ``ok`` holds from each sample to the last."""
    return np.flip(np.logical_and.accumulate(np.flip(ok, axis=1), axis=1), axis=1)


def arrival(reference) -> np.ndarray:
    """``(B,)`` the first sample from which each ``reference (B, K, p)`` stays at its last."""
    ref = np.asarray(reference)
    return np.argmax(_from_here_on((ref == ref[:, -1:]).all(axis=-1)), axis=1)


def at_rest(position, derivatives: Sequence, reference, scales, own_length, dt: float,
            tolerances: Sequence[float] = TOLERANCES) -> Rest:
    """The first sample from which each path stays at rest on its last waypoint to its end.

    Args:
        position: ``(B, K, p)`` output ``y`` at the samples ``t_k = k dt``.
        derivatives: ``d`` arrays ``(B, K, p)``: ``y', y'', ...`` (``d <= len(tolerances) -
            1``).
        reference: ``(B, K, p)``, ending on (holding) the last waypoints.
        scales: ``(B,)`` ``L`` (:func:`scale`).
        own_length: ``(B,)`` the path's own samples (the export is never shorter).
        dt: [s]. tolerances: per order, in ``L / s^j`` (module docstring).

    Returns:
        :class:`Rest`.
    """
    position, reference = np.asarray(position, np.float64), np.asarray(reference)
    batch, samples = position.shape[:2]
    if len(derivatives) >= len(tolerances):
        raise ValueError(f"{len(derivatives)} derivatives need {len(derivatives) + 1} "
                         f"tolerances, got {len(tolerances)}")
    L = np.asarray(scales, np.float64).reshape(batch, 1)
    ok, worst = np.ones((batch, samples), bool), []
    for j, tol in enumerate(tolerances[:len(derivatives) + 1]):  # one (B, K, p) at a time
        e = position - reference[:, -1:] if j == 0 else derivatives[j - 1]
        ratio = np.abs(np.asarray(e, np.float64)).max(axis=-1) / (tol * L)  # (B, K)
        ok &= ratio <= 1.0
        worst.append(ratio[:, -1])
    stays = _from_here_on(ok)
    settled = stays[:, -1]
    first = np.argmax(stays, axis=1)
    end = np.maximum(first, np.asarray(own_length).reshape(batch) - 1)
    length = np.where(settled, end + 1, samples)
    late = np.maximum(first - arrival(reference), 0) * dt  # k dt, to 12 digits: 0.55 not 0.55..02
    settle_time = np.where(settled, np.round(late, 12), np.nan)
    return Rest(length.astype(np.int64), settle_time, settled, np.stack(worst, -1))


def hold_last(reference, steps: int):
    """``reference (B, K, p)`` followed by ``steps`` copies of its last sample."""
    reference = np.asarray(reference)
    tail = np.repeat(reference[:, -1:], steps, axis=1)
    return np.concatenate([reference, tail], axis=1)
