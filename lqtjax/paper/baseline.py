"""The two-step baseline the paper argues against: splining, then ideal feedforward (§1, §7).

The corners of a straight-line reference are rounded by "linear segments with parabolic blends"
(Paul 1981; Craig 1986, §7.3, the via-point formulation): every axis moves along the straight
lines at constant velocity and, around each via point, blends from one velocity to the next
with constant acceleration of magnitude ``accel_max``. With acceleration feedforward and exact
initial conditions a computed-torque plant (21) follows this spline exactly, so the baseline's
response *is* the spline: :func:`parabolic_blend` returns position, velocity and acceleration on
the grid.

The method fails when a segment is too short to fit the blends at its ends (§1): then
:func:`parabolic_blend` raises :class:`BlendInfeasibleError`, whose ``violations`` say which
segment and axis, the blend time needed, the time available, and the acceleration that would
be needed. This module is NumPy (a baseline, never traced); it returns ``jnp`` arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

_TOL = 1e-12  # [s] slack on "linear time >= 0" so that exactly-fitting blends pass


class BlendTrajectory(NamedTuple):
    """A spline sampled on the grid ``t_k = k dt``.

    Attributes:
        t: ``(N+1,)`` times [s].
        q: ``(N+1, p)`` positions.
        qd: ``(N+1, p)`` velocities [units/s].
        qdd: ``(N+1, p)`` accelerations [units/s^2] (piecewise constant; at a switching sample
            the value of the piece that starts there).
    """

    t: Array
    q: Array
    qd: Array
    qdd: Array


class BlendPlan(NamedTuple):
    """Craig's via-point quantities, per axis (NumPy arrays).

    Attributes:
        via_times: ``(W,)`` times ``T_k`` of the via points [s]; ``T_0 = 0``.
        durations: ``(W-1,)`` segment durations ``t_d`` [s].
        blend_times: ``(W, p)`` blend durations ``t_k`` [s]. Interior blends are centred on
            ``T_k``; the first lies in ``[0, t_0]``, the last in ``[T_end - t_end, T_end]``.
        accels: ``(W, p)`` signed blend accelerations.
        velocities: ``(W-1, p)`` velocities of the linear segments.
        linear_times: ``(W-1, p)`` durations of the linear parts; negative means infeasible.
    """

    via_times: np.ndarray
    durations: np.ndarray
    blend_times: np.ndarray
    accels: np.ndarray
    velocities: np.ndarray
    linear_times: np.ndarray


class BlendViolation(NamedTuple):
    """One segment/axis where the blends do not fit.

    Attributes:
        segment: segment index ``i`` (waypoint ``i`` to ``i + 1``).
        axis: coordinate index.
        time_needed: blend time the segment must contain [s] (``inf`` if the start/end blend
            cannot reach the segment's velocity at all).
        time_available: the segment duration ``t_d`` [s].
        accel_needed: smallest acceleration magnitude on this axis that makes this segment
            feasible with the same durations (bisection, relative accuracy ~1e-9).
    """

    segment: int
    axis: int
    time_needed: float
    time_available: float
    accel_needed: float


class BlendInfeasibleError(ValueError):
    """Raised when segments are too short for the parabolic blends at ``accel_max``.

    Attributes:
        violations: tuple of :class:`BlendViolation`, one per infeasible segment and axis.
    """

    def __init__(self, violations: tuple[BlendViolation, ...]):
        self.violations = tuple(violations)
        v = self.violations[0]
        more = f" (and {len(self.violations) - 1} more)" if len(self.violations) > 1 else ""
        super().__init__(
            f"segment {v.segment} (waypoint {v.segment} -> {v.segment + 1}), axis {v.axis}, is "
            f"too short for the parabolic blends: they need {v.time_needed:.6g} s but the "
            f"segment lasts {v.time_available:.6g} s; feasible only with acceleration "
            f">= {v.accel_needed:.6g}{more}"
        )


# ----------------------------------------------------------------------------- planning


def _durations(w: np.ndarray, speed, segment_durations) -> np.ndarray:
    if (speed is None) == (segment_durations is None):
        raise ValueError("give exactly one of speed and segment_durations")
    if segment_durations is not None:
        td = np.asarray(segment_durations, np.float64)
        if td.shape != (w.shape[0] - 1,):
            raise ValueError(
                f"segment_durations must have shape ({w.shape[0] - 1},) (W-1), got {td.shape}"
            )
    else:
        if np.ndim(speed) != 0 or not float(speed) > 0 or not np.isfinite(speed):
            raise ValueError(f"speed must be a positive finite scalar, got {speed!r}")
        td = np.linalg.norm(np.diff(w, axis=0), axis=-1) / float(speed)
    if not np.all(td > 0) or not np.all(np.isfinite(td)):
        raise ValueError(
            f"segment durations must be positive and finite (repeated waypoints?), got {td}"
        )
    return td


def _accel(accel_max, p: int) -> np.ndarray:
    a = np.asarray(accel_max, np.float64)
    if a.shape not in ((), (p,)) or not np.all(a > 0) or not np.all(np.isfinite(a)):
        raise ValueError(
            f"accel_max must be positive and finite, a scalar or shape ({p},), got {accel_max!r}"
        )
    return np.broadcast_to(a, (p,))


def _axis_plan(th: np.ndarray, td: np.ndarray, a: float):
    """Craig's via-point formulas for one axis: ``(blend_times, accels, velocities, linear)``."""
    n = th.shape[0]
    tb, acc, vel, lin = np.zeros(n), np.zeros(n), np.zeros(n - 1), np.zeros(n - 1)
    dth = np.diff(th)
    if n == 2:  # single segment: symmetric LSPB
        disc = td[0] ** 2 - 4.0 * abs(dth[0]) / a
        t = td[0] / 2 - np.sqrt(disc) / 2 if disc >= 0 else np.inf
        tb[:] = t
        vel[0] = dth[0] / (td[0] - t) if disc >= 0 else np.nan
        acc[:] = np.sign(dth[0]) * a * np.array([1.0, -1.0])
        lin[0] = td[0] - 2 * t
        return tb, acc, vel, lin
    vel[:] = dth / td
    for k, j, s in ((0, 0, 1.0), (n - 1, n - 2, -1.0)):  # first and last blends
        acc[k] = s * np.sign(dth[j]) * a  # towards the segment at the start, to rest at the end
        disc = td[j] ** 2 - 2.0 * abs(dth[j]) / a
        tb[k] = td[j] - np.sqrt(disc) if disc >= 0 else np.inf
        vel[j] = dth[j] / (td[j] - tb[k] / 2) if disc >= 0 else np.nan
    dv = np.diff(vel)
    acc[1:-1] = np.sign(dv) * a
    tb[1:-1] = np.abs(dv) / a
    need = tb[:-1] / 2 + tb[1:] / 2
    need[0] += tb[0] / 2  # the start blend lies wholly inside segment 0
    need[-1] += tb[-1] / 2  # the end blend wholly inside the last segment
    lin[:] = td - need
    return tb, acc, vel, lin


def blend_plan(
    waypoints: ArrayLike,
    accel_max: ArrayLike,
    *,
    speed: float | None = None,
    segment_durations: ArrayLike | None = None,
) -> BlendPlan:
    """Craig's via-point parabolic-blend plan, without checking feasibility.

    Segment durations are ``t_d,i = |w_{i+1} - w_i| / speed`` (Euclidean distance at the given
    path speed), or ``segment_durations``. Per axis, with ``a = accel_max`` (Craig 1986, §7.3):

    * interior via ``k``: ``v_jk = Δθ_jk / t_d,jk``, ``t_k = |v_kl - v_jk| / a`` (centred on
      ``T_k``);
    * start: ``t_0 = t_d - sqrt(t_d^2 - 2 |Δθ| / a)``, ``v_01 = Δθ / (t_d - t_0 / 2)``; the end
      is symmetric (the first and last lines are therefore slightly faster than ``Δθ / t_d``);
    * one segment (``W = 2``): symmetric LSPB, ``t_b = t_d / 2 - sqrt(t_d^2 - 4 |Δθ| / a) / 2``.

    The trajectory starts at rest at ``w_0`` at ``t = 0`` and stops at ``w_{W-1}`` at
    ``T_end = sum(t_d)``; interior via points are *not* passed through: at ``T_k`` each axis is
    off by ``accel_k t_k^2 / 8``.

    Args:
        waypoints: ``(W, p)`` via points, ``W >= 2``.
        accel_max: blend acceleration magnitude (scalar or ``(p,)`` per axis) [units/s^2] > 0.
        speed: path speed [units/s] (exclusive with ``segment_durations``).
        segment_durations: ``(W-1,)`` segment durations [s].

    Returns:
        :class:`BlendPlan`.
    """
    w = np.asarray(waypoints, np.float64)
    if w.ndim != 2 or w.shape[0] < 2 or w.shape[1] < 1:
        raise ValueError(f"waypoints must have shape (W, p) with W >= 2, got shape {w.shape}")
    td = _durations(w, speed, segment_durations)
    a = _accel(accel_max, w.shape[1])
    cols = [_axis_plan(w[:, i], td, float(a[i])) for i in range(w.shape[1])]
    tb, acc, vel, lin = (np.stack([c[j] for c in cols], axis=-1) for j in range(4))
    via = np.concatenate([[0.0], np.cumsum(td)])
    return BlendPlan(via, td, tb, acc, vel, lin)


def _accel_needed(th: np.ndarray, td: np.ndarray, a: float, seg: int) -> float:
    """Smallest acceleration making segment ``seg`` of one axis feasible (bisection)."""

    def ok(x):
        return _axis_plan(th, td, x)[3][seg] >= -_TOL

    lo, hi = a, 2.0 * a
    while not ok(hi):
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
        if hi - lo <= 1e-10 * hi:
            break
    return hi


def blend_violations(
    waypoints: ArrayLike,
    accel_max: ArrayLike,
    *,
    speed: float | None = None,
    segment_durations: ArrayLike | None = None,
) -> tuple[BlendViolation, ...]:
    """Every segment and axis whose blends do not fit (empty if the spline is feasible).

    Args: as :func:`blend_plan`.

    Returns:
        Tuple of :class:`BlendViolation`, ordered by segment then axis.
    """
    plan = blend_plan(waypoints, accel_max, speed=speed, segment_durations=segment_durations)
    w = np.asarray(waypoints, np.float64)
    a = _accel(accel_max, w.shape[1])
    out = []
    for seg, ax in zip(*np.nonzero(~(plan.linear_times >= -_TOL)), strict=True):
        td = plan.durations[seg]
        need = td - plan.linear_times[seg, ax]
        out.append(
            BlendViolation(
                int(seg),
                int(ax),
                float(need) if np.isfinite(need) else float("inf"),
                float(td),
                _accel_needed(w[:, ax], plan.durations, float(a[ax]), int(seg)),
            )
        )
    return tuple(out)


# ----------------------------------------------------------------------------- sampling


def _pieces(th: np.ndarray, plan: BlendPlan, ax: int):
    """``(start_time, q_start, v_start, accel)`` of the pieces of one axis, in time order."""
    via, tb = plan.via_times, plan.blend_times[:, ax]
    acc, vel = plan.accels[:, ax], plan.velocities[:, ax]
    n = th.shape[0]

    def line(j, t):  # segment j's line; the first continues the start blend (rest at th[0])
        if j == 0:
            return th[0] + vel[0] * (t - tb[0] / 2)
        return th[j] + vel[j] * (t - via[j])

    out = [(0.0, th[0], 0.0, acc[0]), (tb[0], line(0, tb[0]), vel[0], 0.0)]
    for k in range(1, n - 1):
        s = via[k] - tb[k] / 2
        out += [(s, line(k - 1, s), vel[k - 1], acc[k]), (s + tb[k], line(k, s + tb[k]), vel[k], 0)]
    s = via[-1] - tb[-1]
    out += [(s, line(n - 2, s), vel[-1], acc[-1]), (via[-1], th[-1], 0.0, 0.0)]
    return out


def parabolic_blend(
    waypoints: ArrayLike,
    accel_max: ArrayLike,
    dt: float,
    n_steps: int,
    *,
    speed: float | None = None,
    segment_durations: ArrayLike | None = None,
    check: bool = True,
) -> BlendTrajectory:
    """Linear segments with parabolic blends (Craig's via points), sampled on ``t_k = k dt``.

    See :func:`blend_plan` for the formulas. The trajectory starts at rest at ``w_0``, is C1
    (continuous velocity), has ``|qdd| = accel_max`` in the blends and 0 elsewhere, and holds
    ``w_{W-1}`` at rest after ``T_end = sum(t_d)``.

    Args:
        waypoints: ``(W, p)`` via points.
        accel_max: blend acceleration magnitude, scalar or ``(p,)`` [units/s^2].
        dt: sample period [s].
        n_steps: number of intervals ``N``.
        speed: path speed [units/s] (exclusive with ``segment_durations``).
        segment_durations: ``(W-1,)`` segment durations [s].
        check: if True (default) raise :class:`BlendInfeasibleError` when a segment is too short
            for its blends. If False, sample Craig's formulas as they are: where blends overlap
            the samples are neither C1 nor faithful, and NaN where a start/end blend has no real
            solution; use :func:`blend_violations` for the report.

    Returns:
        :class:`BlendTrajectory` of ``jnp`` arrays; dtype of ``waypoints`` if floating, else JAX's
        default float.

    Raises:
        BlendInfeasibleError: if ``check`` and a segment is too short for its blends.
    """
    if not isinstance(dt, int | float) or isinstance(dt, bool) or not dt > 0:
        raise ValueError(f"dt must be a positive Python float, got {dt!r}")
    if not isinstance(n_steps, int) or isinstance(n_steps, bool) or n_steps < 1:
        raise ValueError(f"n_steps must be an int >= 1, got {n_steps!r}")
    plan = blend_plan(waypoints, accel_max, speed=speed, segment_durations=segment_durations)
    if check and not np.all(plan.linear_times >= -_TOL):
        raise BlendInfeasibleError(
            blend_violations(waypoints, accel_max, speed=speed, segment_durations=segment_durations)
        )
    w = np.asarray(waypoints, np.float64)
    t = np.arange(n_steps + 1) * float(dt)
    q, qd, qdd = (np.zeros((t.size, w.shape[1])) for _ in range(3))
    for ax in range(w.shape[1]):
        for s, q0, v0, a in _pieces(w[:, ax], plan, ax):  # later pieces override earlier ones
            m, tau = t >= s, t - s
            q[m, ax] = (q0 + v0 * tau + 0.5 * a * tau**2)[m]
            qd[m, ax] = (v0 + a * tau)[m]
            qdd[m, ax] = a
    wj = jnp.asarray(waypoints)
    dtype = wj.dtype if jnp.issubdtype(wj.dtype, jnp.inexact) else jnp.result_type(float)
    return BlendTrajectory(*(jnp.asarray(x, dtype) for x in (t, q, qd, qdd)))


def blend_lines(waypoints: ArrayLike, accel_max: ArrayLike, dt: float, n_steps: int, *,
                speed: float) -> Array:
    """The straight-line reference that Craig's parabolic blends round, sampled on the grid.

    Per axis, the lines of :func:`blend_plan`: at rest at ``w_0`` until half the
    first blend, ``t_0 / 2``; then line j, ``w_j + v_j (t - s_j)`` with ``s_0 = t_0 / 2`` and
    ``s_j = T_j``, through the via point ``w_{j+1}`` at ``T_{j+1}`` (the first and last lines
    are slightly faster than ``|Δw| / t_d``: the blends to and from rest take time); at rest at
    ``w_{W-1}`` from ``T_end - t_end / 2``. :func:`parabolic_blend` is exactly
    this polyline in time with every velocity jump replaced by a constant-acceleration blend, so
    giving it to LQT compares the two ways of rounding the *same* corners.

    Args: as :func:`parabolic_blend` (the plan must be feasible to be
        meaningful).

    Returns:
        ``(N+1, p)`` positions.
    """
    plan = blend_plan(waypoints, accel_max, speed=speed)
    w = np.asarray(waypoints, float)
    t = dt * np.arange(n_steps + 1)
    out = np.empty((t.size, w.shape[1]))
    starts = plan.via_times[:-1].copy()
    for ax in range(w.shape[1]):
        tb, vel = plan.blend_times[:, ax], plan.velocities[:, ax]
        starts[0] = tb[0] / 2
        q = np.full(t.shape, w[0, ax])
        for j, s in enumerate(starts):  # later lines override earlier ones
            m = t >= s
            q[m] = w[j, ax] + vel[j] * (t[m] - s)
        q[t >= plan.via_times[-1] - tb[-1] / 2] = w[-1, ax]
        out[:, ax] = q
    return jnp.asarray(out)
