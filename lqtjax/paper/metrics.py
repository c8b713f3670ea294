"""The paper's measures of simulated signals: oscillation after corners, saw-tooth ramp lag and
corner error (§6), and path deviation from a polyline (§5 and the spline comparison)."""

from __future__ import annotations

import numpy as np
from jax.typing import ArrayLike


def sign_changes(e: ArrayLike, threshold: float) -> int:
    """Sign changes of ``e`` counted with hysteresis: only samples with ``|e| > threshold`` count.

    Small ripples around zero, and a signal that lingers near zero, do not count; a swing from
    above ``+threshold`` to below ``-threshold`` (or back) counts once.
    """
    e = np.asarray(e, float).ravel()
    s = np.sign(e[np.abs(e) > threshold])
    return int(np.count_nonzero(s[1:] != s[:-1])) if s.size else 0


def corner_oscillations(t: ArrayLike, e: ArrayLike, corners, *, threshold: float,
                        before: float = 0.0, after: float = 1.0) -> list[int]:
    """:func:`sign_changes` of ``e`` in ``[t_c - before, t_c + after]`` for every corner.

    With ``before = 0`` the window starts at the corner: a law whose error flips sign once at the
    corner (P feedback: the lag (45) changes sign with the slope) counts 1, an error that rings
    counts every swing through ``±threshold``, a corner rounded without overshoot counts 0.
    """
    t, e = np.asarray(t), np.asarray(e).reshape(len(t), -1)[:, 0]
    return [sign_changes(e[(t >= c - before) & (t <= c + after)], threshold) for c in corners]


def sawtooth_metrics(t: ArrayLike, reference: ArrayLike, e: ArrayLike, corners, *,
                     margin: float = 0.5, threshold: float = 1e-3, after: float = 1.0) -> dict:
    """The §6 measures of one joint's response to a saw-tooth.

    Args:
        t: ``(N+1,)``; reference, e: ``(N+1, 1)`` (or ``(N+1,)``).
        corners: the corner times [s] to measure at (peaks and troughs; each needs
            ``[t_c - margin, t_c + after]`` inside the simulation).
        margin: the ramps are the samples of nonzero slope farther than ``margin`` from every
            slope change of the reference (found from its samples: corners, the start, a final
            hold) and from the record's ends; the corner windows are the samples within
            ``margin`` of ``corners``.
        threshold: [rad] hysteresis of :func:`sign_changes` (e.g. 10% of the lag (45)).
        after: window ``[t_c, t_c + after]`` of the oscillation count [s].

    Returns:
        dict with ``ramp_error_rising`` / ``ramp_error_falling`` (mean e on the rising / falling
        ramps), ``ramp_error_max`` (max |e| on the ramps), ``corner_error_peak`` (max |e| near
        the corners) and ``sign_changes_per_corner`` (list), ``sign_changes_max``.
    """
    t = np.asarray(t)
    r, e = (np.asarray(a, float).reshape(len(t), -1)[:, 0] for a in (reference, e))
    c = np.asarray(corners, float)
    slope = np.gradient(r, t)
    d2 = np.abs(np.diff(r, 2))
    kinks = t[1:-1][d2 > 1e-6 * max(float(np.max(np.abs(np.diff(r)))), 1e-300)]
    events = np.concatenate([c, kinks, t[[0, -1]]])  # every slope change, and the record ends
    ramp = (np.min(np.abs(t[:, None] - events[None, :]), axis=1) > margin) & (slope != 0)
    near = np.min(np.abs(t[:, None] - c[None, :]), axis=1) <= margin
    osc = corner_oscillations(t, e, c, threshold=threshold, after=after)
    return {
        "ramp_error_rising": float(np.mean(e[ramp & (slope > 0)])),
        "ramp_error_falling": float(np.mean(e[ramp & (slope < 0)])),
        "ramp_error_max": float(np.max(np.abs(e[ramp]))),
        "corner_error_peak": float(np.max(np.abs(e[near]))),
        "sign_changes_per_corner": osc,
        "sign_changes_max": int(max(osc)),
    }


def path_deviation(points: ArrayLike, path: ArrayLike) -> np.ndarray:
    """Distance of each point to the polyline ``path`` (the geometric path deviation).

    Args:
        points: ``(N, d)``; path: ``(M, d)`` polyline vertices (consecutive duplicates allowed).

    Returns:
        ``(N,)`` distances to the nearest point of any segment.
    """
    p, w = np.asarray(points, float), np.asarray(path, float)
    a, b = w[:-1], w[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab**2, axis=1), 1e-300)
    out = np.full(p.shape[0], np.inf)
    for i in range(0, p.shape[0], 512):  # chunks: (512, M, d)
        q = p[i:i + 512, None, :]
        s = np.clip(np.sum((q - a) * ab, axis=-1) / L2, 0.0, 1.0)
        d = np.linalg.norm(q - (a + s[..., None] * ab), axis=-1)
        out[i:i + 512] = d.min(axis=1)
    return out
