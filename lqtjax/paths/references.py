"""References ``r(t)`` sampled on the grid ``t_k = k dt``, ``k = 0..N``: shape ``(N+1, p)``.

A batch of references has shape ``(B, N+1, p)``. All samplers are pure ``jax.numpy``; the grid
(``dt``, ``n_steps``) is static (Python numbers), so output shapes are fixed and the samplers
``jit``/``vmap`` over the geometric arguments (waypoints, speed, start).

The paper's references are position-only ("a velocity reference was not available", §5):

* :func:`waypoint_path` -- straight-line segments through waypoints at constant path speed.
* :func:`lines_and_arcs` -- the §5 reference of Fig. 1 (lines joined to a circular arc, sharp
  corner at ``t = 1.0 s``, ``R = 0.5``, ``ds/dt = 1.0``); its event times come from
  :func:`lines_and_arcs_events`.
* :func:`sawtooth` -- the §6 saw-tooth on joint 1 (slopes ``±0.5 rad/s``); corners from
  :func:`sawtooth_corner_times`.
* :func:`random_waypoint_paths` -- reproducible random batches for tests and benchmarks.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

# ----------------------------------------------------------------------------- checks


def _concrete_float(value) -> float | None:
    """``float(value)`` if it is concrete, ``None`` under tracing (checks are then skipped)."""
    try:
        return float(value)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


def _check_positive(name: str, value, *, allow_zero: bool = False) -> None:
    if jnp.ndim(value) != 0:
        raise ValueError(f"{name} must be a scalar, got shape {jnp.shape(value)}")
    v = _concrete_float(value)
    if v is None:
        return
    ok = v >= 0.0 if allow_zero else v > 0.0
    if not (ok and math.isfinite(v)):
        kind = "nonnegative" if allow_zero else "positive"
        raise ValueError(f"{name} must be a finite {kind} number, got {v!r}")


def _check_grid(dt, n_steps) -> None:
    if isinstance(dt, jax.Array) or not isinstance(dt, int | float) or isinstance(dt, bool):
        raise ValueError(f"dt must be a Python float (static grid), got {dt!r}")
    _check_positive("dt", dt)
    if not isinstance(n_steps, int) or isinstance(n_steps, bool) or n_steps < 1:
        raise ValueError(f"n_steps must be an int >= 1, got {n_steps!r}")


def _default_float(dtype=None):
    return jnp.result_type(float) if dtype is None else jnp.dtype(dtype)


# ----------------------------------------------------------------------------- grid


def times(dt: float, n_steps: int, dtype=None) -> Array:
    """The sample times ``t_k = k dt``, ``k = 0..N``.

    Args:
        dt: sample period [s], a positive Python float.
        n_steps: number of intervals ``N >= 1``.
        dtype: floating dtype; default is JAX's default float.

    Returns:
        ``(N+1,)`` times [s].
    """
    _check_grid(dt, n_steps)
    return jnp.arange(n_steps + 1, dtype=_default_float(dtype)) * dt


def away_from(t: ArrayLike, event_times: ArrayLike, margin: float) -> Array:
    """Mask of the samples farther than ``margin`` from every event (corner, transition).

    Use it to measure tracking "away from corners"; ``~away_from(...)`` selects "near corners".

    Args:
        t: ``(N+1,)`` sample times [s].
        event_times: ``(E,)`` event times [s].
        margin: half-width of the excluded window around each event [s].

    Returns:
        ``(N+1,)`` boolean mask.
    """
    t = jnp.asarray(t)
    ev = jnp.atleast_1d(jnp.asarray(event_times))
    if ev.size == 0:
        return jnp.ones(t.shape, bool)
    return jnp.all(jnp.abs(t[:, None] - ev[None, :]) > margin, axis=-1)


# ----------------------------------------------------------------------------- waypoint paths


def _check_waypoints(waypoints: ArrayLike, name: str = "waypoints") -> Array:
    w = jnp.asarray(waypoints)
    if w.ndim != 2:
        raise ValueError(f"{name} must have shape (W, p), got shape {w.shape}")
    if w.shape[0] < 2:
        raise ValueError(f"{name} needs at least 2 waypoints (shape (W, p), W >= 2), got {w.shape}")
    if w.shape[1] < 1:
        raise ValueError(f"{name} must have at least one coordinate, got shape {w.shape}")
    if not jnp.issubdtype(w.dtype, jnp.inexact):
        w = w.astype(jnp.result_type(float))
    return w


def path_lengths(waypoints: ArrayLike) -> Array:
    """Cumulative arc length at each waypoint of the polyline through ``waypoints``.

    Args:
        waypoints: ``(W, p)`` points, ``W >= 2``.

    Returns:
        ``(W,)`` cumulative lengths, starting at 0 (units of the waypoints).
    """
    w = _check_waypoints(waypoints)
    seg = jnp.linalg.norm(jnp.diff(w, axis=0), axis=-1)
    return jnp.concatenate([jnp.zeros((1,), w.dtype), jnp.cumsum(seg)])


def waypoint_times(waypoints: ArrayLike, speed: ArrayLike) -> Array:
    """Times at which :func:`waypoint_path` passes each waypoint (the corner times).

    Args:
        waypoints: ``(W, p)`` points.
        speed: constant path speed ``ds/dt`` (units of the waypoints per second), positive.

    Returns:
        ``(W,)`` times [s]; the first is 0, the last is the end of the motion.
    """
    _check_positive("speed", speed)
    return path_lengths(waypoints) / speed


def waypoint_path(waypoints: ArrayLike, speed: ArrayLike, dt: float, n_steps: int) -> Array:
    """Straight-line segments through ``waypoints`` traversed at constant path speed.

    The arc length is ``s(t) = clip(speed * t, 0, L)`` with ``L`` the total length; the position
    is the linear interpolation of the waypoints on their cumulative lengths. The path starts at
    the first waypoint at ``t = 0`` already moving (the velocity jumps from 0 to ``speed``), has
    sharp corners at the waypoints, and holds the last waypoint for ``t >= L / speed``.
    Zero-length segments are allowed (they are skipped). ``vmap`` over a batch of waypoint arrays
    with equal ``W`` (and over ``speed``).

    Args:
        waypoints: ``(W, p)`` points, ``W >= 2``.
        speed: path speed ``ds/dt > 0`` (waypoint units per second).
        dt: sample period [s].
        n_steps: number of intervals ``N``.

    Returns:
        ``(N+1, p)`` positions, dtype of ``waypoints`` (floating).
    """
    _check_grid(dt, n_steps)
    _check_positive("speed", speed)
    w = _check_waypoints(waypoints)
    cum = path_lengths(w)
    t = jnp.arange(n_steps + 1, dtype=w.dtype) * dt
    s = jnp.clip(speed * t, 0.0, cum[-1])
    i = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, w.shape[0] - 2)
    seg = cum[i + 1] - cum[i]
    frac = jnp.where(seg > 0, (s - cum[i]) / jnp.where(seg > 0, seg, 1.0), 1.0)
    return w[i] + frac[:, None] * (w[i + 1] - w[i])


def random_waypoints(
    key: Array,
    batch: int,
    n_waypoints: int,
    dim: int,
    *,
    extent: float = 1.0,
    center: ArrayLike | None = None,
    dtype=None,
) -> Array:
    """Random waypoints, uniform in the box ``center ± extent`` in every coordinate.

    Args:
        key: ``jax.random`` key; the same key gives the same waypoints.
        batch: number of paths ``B >= 1``.
        n_waypoints: waypoints per path ``W >= 2``.
        dim: coordinates per waypoint ``p >= 1``.
        extent: half-width of the box (units of the path), positive.
        center: ``(p,)`` centre of the box; default the origin.
        dtype: floating dtype; default is JAX's default float.

    Returns:
        ``(B, W, p)`` waypoints.
    """
    for name, v, lo in (("batch", batch, 1), ("n_waypoints", n_waypoints, 2), ("dim", dim, 1)):
        if not isinstance(v, int) or isinstance(v, bool) or v < lo:
            raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
    _check_positive("extent", extent)
    dtype = _default_float(dtype)
    c = jnp.zeros((dim,), dtype) if center is None else jnp.asarray(center, dtype)
    if c.shape != (dim,):
        raise ValueError(f"center must have shape ({dim},) (dim), got shape {c.shape}")
    u = jax.random.uniform(key, (batch, n_waypoints, dim), dtype, minval=-1.0, maxval=1.0)
    return c + extent * u


def random_waypoint_paths(
    key: Array,
    batch: int,
    n_waypoints: int,
    dim: int,
    dt: float,
    n_steps: int,
    *,
    speed: float = 1.0,
    extent: float = 1.0,
    center: ArrayLike | None = None,
    dtype=None,
) -> Array:
    """A reproducible batch of random :func:`waypoint_path` references.

    The waypoints are :func:`random_waypoints` ``(key, batch, n_waypoints, dim, extent=extent,
    center=center)``; each path is traversed at ``speed`` and holds its last waypoint.

    Args:
        key: ``jax.random`` key.
        batch: number of paths ``B``.
        n_waypoints: waypoints per path ``W >= 2``.
        dim: coordinates ``p``.
        dt: sample period [s].
        n_steps: number of intervals ``N``.
        speed: path speed (units per second), positive.
        extent: half-width of the waypoint box, positive.
        center: ``(p,)`` centre of the waypoint box; default the origin.
        dtype: floating dtype; default is JAX's default float.

    Returns:
        ``(B, N+1, p)`` references.
    """
    _check_grid(dt, n_steps)
    _check_positive("speed", speed)
    w = random_waypoints(key, batch, n_waypoints, dim, extent=extent, center=center, dtype=dtype)
    return jax.vmap(lambda wi: waypoint_path(wi, speed, dt, n_steps))(w)


# ----------------------------------------------------------------------------- §5 lines and arcs


class LinesAndArcsEvents(NamedTuple):
    """Event times [s] of :func:`lines_and_arcs` (all shifted by ``lead_in``).

    Attributes:
        start: the motion starts (velocity jumps from 0 to ``speed``).
        corner: the sharp 90° corner (``+x`` turns to ``+y``); ``1.0 s`` with the defaults.
        line_to_arc: tangent transition from the second line onto the arc (curvature jump).
        arc_to_line: tangent transition from the arc onto the last line (curvature jump).
        end: the motion stops (the reference holds from here on).
    """

    start: float
    corner: float
    line_to_arc: float
    arc_to_line: float
    end: float


def _lines_and_arcs_lengths(radius, speed, corner_time, side_length):
    _check_positive("radius", radius)
    _check_positive("speed", speed)
    _check_positive("corner_time", corner_time)
    _check_positive("side_length", side_length, allow_zero=True)
    a = speed * corner_time  # first line, along +x
    return a, side_length, math.pi * radius, side_length  # line, line, half circle, line


def lines_and_arcs_events(
    *,
    radius: float = 0.5,
    speed: float = 1.0,
    corner_time: float = 1.0,
    side_length: float = 0.5,
    lead_in: float = 0.0,
) -> LinesAndArcsEvents:
    """The event times of :func:`lines_and_arcs` with the same keyword arguments.

    With the defaults: ``start = 0``, ``corner = 1.0``, ``line_to_arc = 1.5``,
    ``arc_to_line = 1.5 + π/2 ≈ 3.0708`` and ``end = 2 + π/2 ≈ 3.5708`` seconds.

    Returns:
        :class:`LinesAndArcsEvents` of Python floats [s].
    """
    _check_positive("lead_in", lead_in, allow_zero=True)
    lengths = _lines_and_arcs_lengths(radius, speed, corner_time, side_length)
    cum = [0.0]
    for length in lengths:
        cum.append(cum[-1] + float(length))
    return LinesAndArcsEvents(*(float(lead_in + c / speed) for c in cum))


def lines_and_arcs(
    dt: float,
    n_steps: int,
    *,
    radius: float = 0.5,
    speed: float = 1.0,
    corner_time: float = 1.0,
    side_length: float = 0.5,
    start: ArrayLike = (0.0, 0.0),
    lead_in: float = 0.0,
    dtype=None,
) -> Array:
    """The §5 reference (Fig. 1): straight lines joined to a circular arc, at constant speed.

    The paper gives only ``R = 0.5``, ``ds/dt = 1.0`` and a sharp corner at ``t = 1.0 s``; this is
    the geometry chosen here, in metres relative to ``start = (x0, y0)`` and with ``a = speed *
    corner_time`` (1 m by default), ``b = side_length``, ``R = radius``:

    1. line ``(0, 0) -> (a, 0)`` along ``+x``, length ``a``;
    2. sharp 90° corner at ``(a, 0)``, then line ``(a, 0) -> (a, b)`` along ``+y``, length ``b``;
    3. tangent transition onto a counter-clockwise half circle of radius ``R`` centred at
       ``(a - R, b)``, from ``(a, b)`` over ``(a - R, b + R)`` to ``(a - 2R, b)``, length ``πR``;
    4. tangent transition onto the line ``(a - 2R, b) -> (a - 2R, 0)`` along ``-y``, length ``b``;
    5. hold at ``(a - 2R, 0)``.

    With the defaults (``a = 2R = 1``) the path is a closed "D": it ends where it started, spans
    ``[x0, x0 + 1] x [y0, y0 + 1]``, has length ``2 + π/2 ≈ 3.5708 m`` and lasts ``3.5708 s``;
    the events are at ``t = 0`` (start), ``1.0`` (corner), ``1.5`` (line->arc), ``3.0708``
    (arc->line), ``3.5708`` (end), see :func:`lines_and_arcs_events`. For a planar two-link arm
    at the origin with reach about 0.3-1.4 m, ``start = (-0.5, 0.35)`` keeps every point between
    0.35 m and 1.35 m from the base.

    The motion starts at ``t = lead_in`` (the reference holds ``start`` before), already at
    ``speed``.

    Args:
        dt: sample period [s].
        n_steps: number of intervals ``N``.
        radius: arc radius ``R`` [m].
        speed: path speed ``ds/dt`` [m/s].
        corner_time: time of the sharp corner after the motion starts [s].
        side_length: length ``b`` of the two lines along ``±y`` [m], nonnegative.
        start: ``(2,)`` starting point [m].
        lead_in: time the reference holds ``start`` before moving [s], nonnegative.
        dtype: floating dtype; default that of ``start`` if floating, else JAX's default float.

    Returns:
        ``(N+1, 2)`` positions [m].
    """
    _check_grid(dt, n_steps)
    _check_positive("lead_in", lead_in, allow_zero=True)
    a, b, arc, _ = _lines_and_arcs_lengths(radius, speed, corner_time, side_length)
    x0 = jnp.asarray(start)
    if x0.shape != (2,):
        raise ValueError(f"start must have shape (2,), got shape {x0.shape}")
    if dtype is None:
        dtype = x0.dtype if jnp.issubdtype(x0.dtype, jnp.inexact) else _default_float()
    x0 = x0.astype(dtype)
    t = jnp.arange(n_steps + 1, dtype=dtype) * dt
    s = jnp.clip(speed * (t - lead_in), 0.0, a + 2 * b + arc)
    theta = (s - a - b) / radius  # angle on the arc, 0 at (a, b)
    pieces = [
        jnp.stack([s, jnp.zeros_like(s)], -1),  # 1. +x
        jnp.stack([jnp.full_like(s, a), s - a], -1),  # 2. +y
        jnp.stack([a - radius + radius * jnp.cos(theta), b + radius * jnp.sin(theta)], -1),  # 3.
        jnp.stack([jnp.full_like(s, a - 2 * radius), b - (s - a - b - arc)], -1),  # 4. -y
    ]
    conds = [s < a, s < a + b, s < a + b + arc]
    idx = jnp.select(conds, [0, 1, 2], 3)
    out = jnp.take_along_axis(jnp.stack(pieces, 0), idx[None, :, None], axis=0)[0]
    return x0 + out


# ----------------------------------------------------------------------------- §6 saw-tooth


def _sawtooth_check(slope, amplitude, lead_in):
    _check_positive("slope", slope)
    _check_positive("amplitude", amplitude)
    _check_positive("lead_in", lead_in, allow_zero=True)


def sawtooth(
    dt: float,
    n_steps: int,
    *,
    slope: float = 0.5,
    amplitude: float = 0.5,
    lead_in: float = 0.0,
    dtype=None,
) -> Array:
    """The §6 saw-tooth: a triangle wave with slopes ``±slope`` and sharp corners, from 0.

    ``r(t) = A tri(slope (t - lead_in) / A)`` for ``t >= lead_in`` and 0 before, where ``A`` is
    the amplitude and ``tri`` is the unit triangle wave of period 4 with ``tri(0) = 0``, rising
    with slope 1 on ``[0, 1]``, falling on ``[1, 3]`` and rising on ``[3, 4]``:
    ``tri(x) = |((x - 1) mod 4) - 2| - 1``. So the reference rises from 0 at ``+slope`` to ``+A``,
    falls at ``-slope`` to ``-A``, rises again, ...; the period is ``4 A / slope`` and the corners
    are at ``lead_in + (2k + 1) A / slope`` (see :func:`sawtooth_corner_times`). With the defaults
    (``slope = 0.5 rad/s``, the paper's ``±0.5 rad/s``, and ``A = 0.5 rad``) the period is 4 s and
    the corners are at 1, 3, 5, ... s.

    Args:
        dt: sample period [s].
        n_steps: number of intervals ``N``.
        slope: magnitude of the slope [rad/s], positive.
        amplitude: peak value ``A`` [rad], positive.
        lead_in: time the reference holds 0 before it starts to rise [s].
        dtype: floating dtype; default is JAX's default float.

    Returns:
        ``(N+1, 1)`` joint-angle reference [rad].
    """
    _check_grid(dt, n_steps)
    _sawtooth_check(slope, amplitude, lead_in)
    t = jnp.arange(n_steps + 1, dtype=_default_float(dtype)) * dt
    x = slope * jnp.maximum(t - lead_in, 0.0) / amplitude
    tri = jnp.abs(jnp.mod(x - 1.0, 4.0) - 2.0) - 1.0
    return (amplitude * tri)[:, None]


def sawtooth_corner_times(
    t_end: float, *, slope: float = 0.5, amplitude: float = 0.5, lead_in: float = 0.0
) -> tuple[float, ...]:
    """Times of the sharp corners of :func:`sawtooth` in ``[0, t_end]``.

    The start of the motion at ``lead_in`` (a slope change from 0 to ``+slope``) is included
    first; then the peaks and troughs at ``lead_in + (2k + 1) A / slope``.

    Returns:
        Tuple of Python floats [s], increasing.
    """
    _sawtooth_check(slope, amplitude, lead_in)
    half = amplitude / slope
    out = [float(lead_in)] if lead_in <= t_end else []
    k = 0
    while lead_in + (2 * k + 1) * half <= t_end:
        out.append(float(lead_in + (2 * k + 1) * half))
        k += 1
    return tuple(out)
