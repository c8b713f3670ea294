"""Per-segment time scaling: each waypoint segment of a path its own slow-down factor.

:func:`time_scale` stretches a whole path by one factor, so its hardest segment sets the pace of
every other (issue 19: 8.6 s on a 5-waypoint path where Ruckig's rest-to-rest segments sum to
6.05 s). Here the path is given by its timed waypoints and each segment ``i`` (waypoint ``i``
to ``i + 1``) gets a factor ``s_i >= 1``:

    t'_0 = t_0,   t'_{i+1} = t'_i + s_i (t_{i+1} - t_i).

**Design.** The retimed waypoints are sampled on the *fixed* grid ``k dt``, ``k = 0..N``, by the
straight lines between them that :func:`lqtjax.paths.waypoints.sample` draws (the first
waypoint held before ``t'_0``, the last after ``t'_{W-1}``), over a static horizon ``N``
(``n_steps``, by default long enough for every segment at ``s_max``). So the shapes stay
static under ``jit``/``vmap``, one Riccati factorisation (fixed ``dt``) serves every probe of
every path, and a batch keeps one time grid (a path that ends early rests at its last waypoint
to the horizon: what ``lqtjax generate`` writes). Arrival is part of the timing: from the first
sample ``k_end = ceil(t'_{W-1} / dt)`` on, rows ``|D A^i x_k - [w_{W-1} if i = 0 else 0]| <=
tol`` (those of :func:`arrival`) hold the path at rest on its last waypoint; they are stage
rows with time-varying bounds (free before ``k_end``), so a probe changes only the bounds and
the reference, never the factorisation.

A timing is feasible by :func:`verdict` (converged, bounds held to ``FEASIBLE_VIOLATION``, at
rest from ``k_end``) and, with ``max_deviation``, when every sample keeps within it of the
waypoints' polyline (:func:`path_deviation` against the waypoints themselves).

**Search**, per path (vmapped; each path its own factors), every probe warm-started from the
last feasible one:

1. ``s = 1`` on every segment; then ``steps`` halvings of one common factor on ``log s`` in
   ``[1, s_max]``: the single factor of :func:`time_scale` (up to the grid), feasible.
2. ``rounds`` rounds of per-segment bisection on ``log s_i`` in ``[1, s_i]``: every open
   segment probes the midpoint of its interval. A feasible probe is kept (every upper end moves
   down); an infeasible one raises the lower end of the segments it blames: those next to the
   waypoint nearest (on the polyline) to each sample beyond the deviation bound (also when the
   solve failed: a corner cut shows where the timing is too fast), else every open segment
   (a failed solve without a corner cut, or only closed segments blamed). Factors never rise
   above the common one, so the total duration is at most the single factor's; with equally
   hard segments they stay near it.
3. A last solve at the kept factors (warm: a few iterations) is the result.

Feasibility need not be monotone in each ``s_i`` (neighbouring segments interact); the search
returns the best timing it verified, not a proven optimum. The retimed times are the
reference's: the deviation bound is geometric, so the trajectory may pass a waypoint a little
before or after its ``t'_i`` (a slow segment lends time to a fast neighbour); the duration to
rest on the last waypoint is exact. Cost per path: ``steps + rounds`` warm-started ADMM
solves on the one factorisation (the compacted search, ``compact=True``: one more for a path
whose every halving was feasible, the probe at ``s = 1``, and one for a path of no feasible
probe; the former ``vmap`` of the whole search: ``steps + rounds + 2``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.constrained.admm import _prepare, _solution
from lqtjax.constrained.factor import _scales
from lqtjax.constrained.limits import arrival
from lqtjax.constrained.problem import (
    DEFAULT_SETTINGS,
    ConstrainedSolution,
    Limits,
    Settings,
    check_settings,
    cold_start,
    verdict,
)
from lqtjax.constrained.search import _search, _search_lanes, resample, retime
from lqtjax.core.system import LinearSystem, rest_state
from lqtjax.core.weights import Weights

__all__ = ["SegmentTiming", "resample", "retime", "segment_scale"]


class SegmentTiming(NamedTuple):
    """Result of :func:`segment_scale` (leading ``...`` = the batch of paths).

    Attributes:
        factors: ``(..., W-1)`` the factor ``s_i >= 1`` of each segment (1 on padding).
        common: ``(...,)`` the one factor for the whole path of the search's first phase (as
            :func:`time_scale` finds it, on this grid); ``s_max`` if none was feasible.
        times: ``(..., W)`` the retimed waypoint times ``t'`` [s].
        duration: ``(...,)`` ``t'_{W-1} - t'_0`` [s].
        end: ``(...,)`` ``k_end``: the first sample at rest on the last waypoint.
        reference: ``(..., N+1, p)`` the retimed reference on ``k dt``.
        deviation: ``(...,)`` largest distance of ``y`` to the waypoints' polyline.
        solution: :class:`ConstrainedSolution` at the factors (samples ``dt`` apart, ``scale``
            1; ``feasible`` and ``reason`` by :func:`verdict` with the deviation bound).
    """

    factors: Array
    common: Array
    times: Array
    duration: Array
    end: Array
    reference: Array
    deviation: Array
    solution: ConstrainedSolution


def _check(points, times, s_max, steps, rounds, tol):
    if not (isinstance(s_max, int | float) and math.isfinite(s_max) and s_max >= 1):
        raise ValueError(f"s_max (the bound of the factors) must be a finite number >= 1, got "
                         f"{s_max!r}")
    for name, v in (("steps", steps), ("rounds", rounds)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{name} must be a non-negative int, got {v!r}")
    if not (np.ndim(tol) == 0 and float(tol) > 0):
        raise ValueError(f"tol must be a positive number, got {tol!r}")
    w, t = np.asarray(points), np.asarray(times, dtype=float)
    if w.ndim < 2 or w.shape[-2] < 2:
        raise ValueError(f"waypoints must have shape (..., W, p) with W >= 2, got {w.shape}")
    try:
        t = np.broadcast_to(t, w.shape[:-1])
    except ValueError:
        raise ValueError(f"times must have shape (..., W) = {w.shape[:-1]} (one per waypoint), "
                         f"got {t.shape}") from None
    if not np.all(np.isfinite(t)) or not np.all(np.isfinite(w)):
        raise ValueError("waypoints and times must be finite (no NaN or inf)")
    d = np.diff(t, axis=-1)
    # a path with fewer waypoints repeats its last waypoint and time (padding, at the tail)
    pad = (d == 0) & np.all(np.diff(w, axis=-2) == 0, axis=-1)
    pad = np.flip(np.cumprod(np.flip(pad, -1), -1), -1).astype(bool)  # only a tail of them
    bad = ~((d > 0) | pad)
    if bad.any():
        at = tuple(int(i) for i in np.argwhere(bad)[0])
        where = (f"path {at[0] if len(at) == 2 else at[:-1]}, " if len(at) > 1 else "") + \
            f"segment {at[-1]}"
        raise ValueError(f"times must increase along each path (segment durations > 0; only "
                         f"a tail repeating the last waypoint and time may pad a path); at "
                         f"{where}: t = {float(t[at[:-1]][at[-1]]):g} then "
                         f"{float(t[at[:-1]][at[-1] + 1]):g}")
    return t, ~pad


def _per_step(bound, N, batch, dtype):
    """A limits bound ``(c,)``, ``(K, c)`` or ``(..., K, c)`` (``K = N`` or ``N + 1``) as
    ``(B, N+1, c)`` (a bound of ``N`` steps repeats its last at ``k = N``, as the solver does)."""
    b = jnp.asarray(bound, dtype)
    if b.ndim >= 2 and b.shape[-2] == N:
        b = jnp.concatenate([b, b[..., -1:, :]], axis=-2)
    b = jnp.broadcast_to(b, (*batch, N + 1, b.shape[-1]))
    return b.reshape(-1, N + 1, b.shape[-1])


def _rest_limits(system, limits, points, times, real, N, batch, tol, dtype):
    """``limits`` with the rest rows of :func:`arrival` on the last waypoints appended (bounds
    ``(B, N+1, c + c_r)``, the rest rows' open: each probe sets them from its ``k_end``), and
    the rest rows ``C (c_r, n)``, their scales ``(c_r,)`` and bounds ``((B, c_r), (B, c_r))``.

    A rest row is scaled like the motion it stops, not by its tolerance (a row scaled by
    ``1/tol`` would be a thousand times its bound while free, and OSQP's relative stopping
    test would accept a violation as large at the arrival): by the limit on the same
    derivative where ``limits`` has one, else by the largest waypoint coordinate over the
    shortest segment duration to the power of the derivative's order."""
    term = arrival(system, points[:, -1:, :], tol)
    B, p = points.shape[0], points.shape[-1]
    c_r, m = term.C.shape[0], limits.Cu.shape[1]
    free = jnp.full((B, N + 1, c_r), jnp.inf, dtype)
    both = Limits(jnp.concatenate([jnp.asarray(limits.Cx, dtype), term.C]),
                  jnp.concatenate([jnp.asarray(limits.Cu, dtype), jnp.zeros((c_r, m), dtype)]),
                  jnp.concatenate([_per_step(limits.lower, N, batch, dtype), -free], axis=-1),
                  jnp.concatenate([_per_step(limits.upper, N, batch, dtype), free], axis=-1))
    Cx, Cu = np.asarray(limits.Cx, float), np.asarray(limits.Cu, float)
    own = np.asarray(_scales(limits.lower, limits.upper))
    reach = max(float(np.abs(np.asarray(points)).max()), float(tol))
    shortest = float(np.min(np.where(real, np.diff(times, axis=-1), np.inf)))
    scale = []
    for j, row in enumerate(np.asarray(term.C, float)):
        same = [i for i in range(Cx.shape[0]) if not Cu[i].any() and np.allclose(Cx[i], row)]
        scale.append(own[same[0]] if same else reach / shortest ** (j // p))
    scale = jnp.asarray(scale, dtype)
    r_lo, r_hi = term.target + term.lower, term.target + term.upper  # (B, c_r)
    return both, term.C, scale, (r_lo / scale, r_hi / scale)


def segment_scale(system: LinearSystem, weights: Weights, waypoints: ArrayLike,
                  times: ArrayLike, dt: float, limits: Limits, x0: ArrayLike | None = None, *,
                  n_steps: int | None = None, tol=1e-3, max_deviation=None,
                  s_max: float = 4.0, steps: int = 8, rounds: int = 10,
                  settings: Settings = DEFAULT_SETTINGS, compact: bool | None = None
                  ) -> SegmentTiming:
    """Slow each waypoint segment of each path by its own smallest feasible factor.

    See the module docstring for the design and the search.

    Args:
        system: ``LinearSystem`` ``A (n, n)``, ``B (n, m)``, ``D (p, n)`` (a chain of
            integrators per output for the rest rows of :func:`arrival`).
        weights: ``Weights(Q, P, S)`` as for :func:`solve_constrained`.
        waypoints: ``(..., W, p)`` positions, ``W >= 2``; leading axes are a batch. A path with
            fewer waypoints repeats its last one (and its time): padding, factor 1.
        times: ``(..., W)`` waypoint times [s], increasing along each path (``t_0 >= 0``: the
            first waypoint is held before it).
        dt: sample period [s] of the reference and the solution.
        limits: :class:`Limits` (see :func:`derivative_limits`); bounds ``(c,)`` or per step
            ``(..., N or N+1, c)`` on the output grid.
        x0: ``(n,)`` or ``(..., n)``; default at rest on each path's first waypoint.
        n_steps: the horizon ``N`` (static); default the fewest steps that hold every path at
            ``s_max`` (``N dt >= s_max max t_{W-1}``); a shorter one is a ``ValueError``.
        tol: the arrival tolerance of :func:`arrival` (position, and each derivative at rest).
        max_deviation: ``()`` or ``(...,)`` bound on the distance of the samples to the
            waypoints' polyline, or None.
        s_max: the largest factor (>= 1).
        steps: halvings of the common factor (phase 1): within ``s_max**(2**-steps)``.
        rounds: per-segment bisection rounds (phase 2).
        settings: :class:`Settings` of the ADMM.
        compact: run the search probe by probe, each through
            :func:`lqtjax.constrained.lanes.solve_lanes` (the finished paths left out of the
            next rounds), the ``s = 1`` probe after the common factor's halvings and only for
            the paths whose every halving was feasible, and the last feasible probe's solution
            kept instead of a final re-solve; default ``True`` unless ``settings.unrolled``.
            ``False``: the former search, one ``vmap`` of ``steps + rounds + 2`` probes (the
            same factors where feasibility is monotone).

    Returns:
        :class:`SegmentTiming`.
    """
    if not isinstance(settings, Settings):
        raise TypeError(f"settings must be a constrained.Settings, got {type(settings).__name__}")
    check_settings(settings)
    if not isinstance(system, LinearSystem):
        raise TypeError(f"system must be an lqtjax.LinearSystem, got {type(system).__name__}")
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not dt > 0:
        raise ValueError(f"dt must be a positive float, got {dt!r}")
    t_np, real = _check(waypoints, times, s_max, steps, rounds, tol)
    points = jnp.asarray(waypoints)
    batch, (Wn, p) = points.shape[:-2], points.shape[-2:]
    need = math.ceil(s_max * float(t_np[..., -1].max()) / dt - 1e-9)
    N = max(need, 1) if n_steps is None else n_steps
    if isinstance(N, bool) or not isinstance(N, int) or N < max(need, 1):
        raise ValueError(f"n_steps must be an int >= {max(need, 1)} (s_max {s_max:g} times the "
                         f"latest waypoint time {float(t_np[..., -1].max()):g} s at dt {dt:g}), "
                         f"got {n_steps!r}")
    dtype = jnp.result_type(points, *system, float)
    B = int(np.prod(batch, dtype=int))
    flat = points.astype(dtype).reshape(B, Wn, p)
    x0 = rest_state(LinearSystem(*(jnp.asarray(a, dtype) for a in system)), flat[:, 0]) \
        if x0 is None else jnp.broadcast_to(jnp.asarray(x0, dtype), (*batch, system.A.shape[0]))
    both, C_rest, scale, rest = _rest_limits(system, limits, flat, t_np.reshape(B, Wn),
                                             real.reshape(B, Wn - 1), N, batch, tol, dtype)
    c_r = C_rest.shape[0]
    reference = jnp.broadcast_to(flat[:, :1], (B, N + 1, p))  # shapes only: the probes resample
    pr = _prepare(system, weights, reference, dt, both, x0.reshape(B, -1), None)
    rows = pr.rows._replace(Cx=pr.rows.Cx.at[-c_r:].set(C_rest / scale[:, None]),
                            CN=pr.rows.CN.at[-c_r:].set(C_rest / scale[:, None]))
    md = jnp.broadcast_to(jnp.asarray(jnp.inf if max_deviation is None else max_deviation,
                                      dtype), batch).reshape(B)
    tt = jnp.asarray(t_np, dtype).reshape(B, Wn)
    if compact is None:
        compact = not settings.unrolled
    with jax.default_matmul_precision("highest"):
        search = _search_lanes if compact else _search
        s, common, out, viol, *_, r, tp, k_end, dev = search(
            pr.system, pr.W, rows, jnp.asarray(dt, dtype), flat, tt,
            jnp.asarray(real).reshape(B, Wn - 1), pr.x0, pr.tgtN,
            cold_start(rows, B, N, dtype, settings), md, jnp.asarray(s_max, dtype), rest,
            settings, steps, rounds, N, c_r)
    sol = _solution(out, viol, pr.system.D, batch, jnp.ones((), dtype))
    ok, reason = verdict(sol.status, sol.violation, dev.reshape(batch), md.reshape(batch))
    sh = lambda a: a.reshape(batch + a.shape[1:])  # noqa: E731
    return SegmentTiming(sh(s), sh(common), sh(tp), sh(tp[:, -1] - tp[:, 0]),
                         sh(k_end.astype(jnp.int32)), sh(r), sh(dev),
                         sol._replace(feasible=ok, reason=reason))
