"""Timed waypoints to sampled references: straight lines between waypoints (the paper's §5).

A path is a list of waypoints ``(W, p)``; its timing comes from time stamps ``t (W,)`` or from a
constant path speed; an optional dwell holds a waypoint for a while (every later time shifts by
it). The sampled reference is the linear interpolation of the timed waypoints on the grid
``t_k = k dt``: the first waypoint is held before its time stamp, the last one after the end.

Paths of different durations are padded to the longest by holding their last point, and a mask
says which samples belong to the path (:func:`references`). Everything here is NumPy on the host
(input preparation), in float64.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

_EPS = 1e-9  # relative slack when a duration is a whole number of samples


class WaypointPath(NamedTuple):
    """One path's waypoints.

    Attributes:
        points: ``(W, p)`` positions, ``W >= 1``.
        t: ``(W,)`` time stamps [s], nondecreasing from ``t[0] >= 0``, or ``None`` (timing from a
            speed).
        dwell: ``(W,)`` seconds to stay at each waypoint (``>= 0``), or ``None`` (the default
            dwell of :func:`references`).
    """

    points: np.ndarray
    t: np.ndarray | None = None
    dwell: np.ndarray | None = None


class ReferenceBatch(NamedTuple):
    """Sampled, padded references of a batch of paths.

    Attributes:
        reference: ``(B, N+1, p)`` positions on ``t_k = k dt``; after a path's end its last point
            is held (padding), so all paths share the length of the longest.
        mask: ``(B, N+1)`` bool, True on the samples of the path itself: ``k < length[b]``.
        length: ``(B,)`` int, samples of each path, ``N_b + 1`` with ``N_b = ceil(end_b / dt)``.
        end: ``(B,)`` time [s] at which each path reaches its last waypoint (after its dwells).
    """

    reference: np.ndarray
    mask: np.ndarray
    length: np.ndarray
    end: np.ndarray


def knots(path: WaypointPath, *, speed: float | None = None,
          dwell: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The times and positions of the polyline a path describes, dwells included.

    Timing: ``path.t`` if given; otherwise from ``speed`` (segment ``i`` takes
    ``|w_{i+1} - w_i| / speed``, starting at ``t = 0``). A dwell ``d_i`` (``path.dwell``, else
    ``dwell`` at every waypoint but the first) stays at waypoint ``i`` for ``d_i`` seconds and
    delays every later waypoint by ``d_i``.

    Args:
        path: the waypoints.
        speed: path speed [units/s], positive; used (and required) only when ``path.t`` is None.
        dwell: default dwell [s] at every waypoint after the first, ``>= 0``.

    Returns:
        ``(times (K,), points (K, p))``, times nondecreasing; ``K = W`` plus one per dwell.
    """
    w = np.asarray(path.points, np.float64)
    if path.t is None:
        if speed is None or not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a positive number when there are no time stamps, "
                             f"got {speed!r}")
        seg = np.linalg.norm(np.diff(w, axis=0), axis=-1) / speed
        t = np.concatenate([[0.0], np.cumsum(seg)])
    else:
        t = np.asarray(path.t, np.float64)
    if path.dwell is not None:
        d = np.asarray(path.dwell, np.float64)
    else:
        d = np.full(w.shape[0], float(dwell))
        d[0] = 0.0
    t = t + np.concatenate([[0.0], np.cumsum(d)[:-1]])  # later waypoints wait for the dwells
    keep = d > 0
    times = np.stack([t, t + d], axis=1)  # arrive, leave
    points = np.stack([w, w], axis=1)
    pick = np.stack([np.ones_like(keep), keep], axis=1).ravel()
    return times.reshape(-1)[pick], points.reshape(-1, w.shape[1])[pick]


def sample(times: np.ndarray, points: np.ndarray, dt: float, n_steps: int) -> np.ndarray:
    """Straight lines through timed points, sampled at ``t_k = k dt``, ``k = 0..n_steps``.

    The first point is held before ``times[0]`` and the last after ``times[-1]``; at a repeated
    time (a jump) the later point wins.

    Args:
        times: ``(K,)`` nondecreasing [s]. points: ``(K, p)``. dt: [s]. n_steps: ``N``.

    Returns:
        ``(N+1, p)`` float64.
    """
    t = dt * np.arange(n_steps + 1)
    points = np.asarray(points, np.float64)
    if len(times) == 1:
        return np.broadcast_to(points[0], (n_steps + 1, points.shape[1])).copy()
    # segment of each sample: the last knot at or before it (right side: a jump takes effect)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    span = times[i + 1] - times[i]
    frac = np.where(span > 0, (t - times[i]) / np.where(span > 0, span, 1.0), 1.0)
    frac = np.clip(frac, 0.0, 1.0)[:, None]
    return points[i] + frac * (points[i + 1] - points[i])


def steps_for(duration: float, dt: float) -> int:
    """The fewest steps ``N`` with ``N dt >= duration`` (to rounding), at least 1."""
    return max(1, math.ceil(duration / dt - _EPS * max(1.0, duration / dt)))


def references(paths: Sequence[WaypointPath], dt: float, *, speed: float | None = None,
               dwell: float = 0.0, hold: float = 0.0) -> ReferenceBatch:
    """Sample a batch of waypoint paths on one grid, padded to the longest.

    Each path is sampled over its own duration (:func:`knots`, :func:`sample`); the batch runs
    ``hold`` seconds past the end of the longest path; shorter paths hold their last point to
    the end (``mask`` False there). Solving over the padded length tracks the held point, so the
    real part of a short path is solved as if the robot stayed at its end.

    Args:
        paths: ``B >= 1`` paths with the same number of coordinates ``p``.
        dt: sample period [s], positive.
        speed: path speed [units/s] for paths without time stamps.
        dwell: default dwell [s] at every waypoint after the first.
        hold: extra time [s] after the longest path ends, ``>= 0``.

    Returns:
        :class:`ReferenceBatch` with ``reference (B, N+1, p)``.
    """
    if not paths:
        raise ValueError("paths must hold at least one path, got none")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    if not (math.isfinite(hold) and hold >= 0):
        raise ValueError(f"hold must be a number >= 0 [s], got {hold!r}")
    p = {np.shape(path.points)[-1] for path in paths}
    if len(p) != 1:
        raise ValueError(f"paths must all have the same number of coordinates, got {sorted(p)}")
    timed = [knots(path, speed=speed, dwell=dwell) for path in paths]
    end = np.array([times[-1] for times, _ in timed])
    n_own = np.array([steps_for(e, dt) for e in end])
    n_steps = int(n_own.max()) + (steps_for(hold, dt) if hold > 0 else 0)
    ref = np.stack([sample(times, points, dt, n_steps) for times, points in timed])
    length = n_own + 1
    mask = np.arange(n_steps + 1)[None, :] < length[:, None]
    return ReferenceBatch(ref, mask, length, end)
