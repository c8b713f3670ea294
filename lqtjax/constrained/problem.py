"""The constrained problem's data: limits, settings, warm starts, results and status codes."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

SOLVED, MAX_ITER, PRIMAL_INFEASIBLE, NON_FINITE = 0, 1, 2, 3
STATUS_NAMES = {SOLVED: "solved", MAX_ITER: "not converged (max_iter reached)", PRIMAL_INFEASIBLE:
                "primal infeasible (certificate)", NON_FINITE: "non-finite iterate"}
FEASIBLE_VIOLATION = 1e-3  # relative bound violation under which a path is called feasible

# The one definition of feasible (solve_constrained, time_scale, torque_limits, the CLI): the
# solver converged, every bound holds to FEASIBLE_VIOLATION, and, where a deviation bound is
# given, the path keeps to it. The verdict names the first part that failed.
FEASIBLE, NOT_CONVERGED, INFEASIBLE, NOT_FINITE, OUT_OF_BOUNDS, DEVIATES = range(6)
VERDICT_NAMES = {FEASIBLE: "feasible", NOT_CONVERGED: "not converged (max_iter reached)",
                 INFEASIBLE: "infeasible (certificate)", NOT_FINITE: "non-finite iterate",
                 OUT_OF_BOUNDS: "bounds violated", DEVIATES: "deviation above the bound"}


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
        rho: initial ADMM step, relative: row i gets ``rho / (a_i' H^-1 a_i)``
            (:func:`row_curvatures`), the middle rung of the ladder.
        rho_terminal: factor on ρ for the terminal rows.
        alpha: over-relaxation in (0, 2).
        eps_abs, eps_rel: OSQP's primal stopping tolerances, in bound-scaled units (bounds
            are ±1): ``|C w - z| <= eps_abs + eps_rel max(|C w|, |z|)``, so a converged path
            holds its bounds to about ``2e-4`` relative (under ``FEASIBLE_VIOLATION``).
        eps_dual: the dual stopping tolerance, relative to the largest term of the reduced
            gradient (``max(|P u|, |the state cost's part|, |C' y|)``; OSQP's default
            ``1e-3``): the optimality of the converged iterate, not its feasibility.
        eps_pinf: tolerance of the primal infeasibility certificate.
        max_iter: iteration limit.
        check_every: iterations between residual checks.
        unrolled: ``lax.scan`` of ``max_iter`` iterations (differentiable) instead of a
            ``lax.while_loop``.
        rho_ladder: rungs of the ρ ladder (odd): ``rho * rho_step**j``, ``|j| <= rho_ladder //
            2``, one Riccati factorisation each, computed once and shared by every path and
            iteration. At each check a path moves to the rung nearest OSQP's update
            ``ρ sqrt((prim / scale) / (dual / scale))``; 1 keeps ρ fixed.
        rho_step: ratio of neighbouring rungs (> 1).
        rho_tolerance: a path changes rung only when OSQP's update factor is more than this
            (or less than its inverse; OSQP's ``adaptive_rho_tolerance``).
        adapt_every: checks between ρ updates.
        anderson: memory of the Anderson acceleration (:mod:`lqtjax.constrained.anderson`)
            of the iteration's variable ``z + y/ρ``; 0 turns it off. It costs about
            ``2 anderson N c`` numbers per path and ``3 anderson N c`` flops an iteration.

        polish: solution polishing (:mod:`lqtjax.constrained.polish`) in the ``while_loop``
            solve (not with ``unrolled``): a path stops ``SOLVED`` on the solution of the
            equality-constrained problem of its guessed active set when that meets the
            stopping rule (``ConstrainedSolution.polished``).
        polish_start, polish_every: iterations before the first attempt and between attempts
            (multiples of ``check_every``).
        polish_sigma: the penalty of the active rows, relative to each row's curvature
            ``1 / (a_i' H^-1 a_i)``; capped at ``0.03 / sqrt(eps)`` of the dtype (about 90 in
            float32, where a larger penalty costs the factorisation its precision).
        polish_refine: multiplier updates on each factorisation (removing the penalty's bias
            by about ``polish_sigma`` each); where ``polish_sigma`` is capped (float32: about
            87) at least ``iteration.CAPPED_REFINE`` = 20.
        polish_passes: at most this many factorisations per attempt (primal-dual active-set
            corrections between them, until the set repeats).
        polish_warm: a path started from nonzero multipliers (a warm start, e.g. ``sol.warm``
            or the previous probe of :func:`time_scale` / :func:`segment_scale`) makes its
            first polishing attempt after this many iterations (a multiple of
            ``check_every``; at most ``polish_start``; 0: before any iteration, on the warm
            start's active set, ``iterations = 0`` when accepted), then at ``polish_start``
            and every ``polish_every`` as a cold start; ``None`` (default): as a cold start.
            Not the default: on the cases of ``experiments/bench_lanes.py`` it cut the
            iterations of the kept ``time_scale`` probes (50 -> 10 or 0) but not the time
            (0.6-1.2x on a loaded 2-core CPU; ``experiments/README.md``).

    Defaults chosen on the families of ``experiments/limits_convergence.py``: over ρ in
    {0.1, 0.3, 1}, memory {5, 10, 20}, ``alpha`` {1.0, 1.6, 1.8}, ``check_every`` {5, 10}, the
    median and the largest iteration counts were lowest near these values.
    """

    rho: float = 0.3
    rho_terminal: float = 30.0
    alpha: float = 1.6
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    eps_dual: float = 1e-3
    eps_pinf: float = 1e-5
    max_iter: int = 10000
    check_every: int = 10
    unrolled: bool = False
    rho_ladder: int = 13
    rho_step: float = 10.0 ** 0.5
    rho_tolerance: float = 5.0
    adapt_every: int = 1
    anderson: int = 10
    polish: bool = True
    polish_start: int = 50
    polish_every: int = 50
    polish_sigma: float = 1e6
    polish_refine: int = 3
    polish_passes: int = 10
    polish_warm: int | None = None


DEFAULT_SETTINGS = Settings()


class WarmStart(NamedTuple):
    """ADMM splitting variables; pass ``sol.warm`` back to warm-start a nearby problem.

    Attributes:
        z: ``(..., N, c)`` stage rows (scaled). y: ``(..., N, c)`` their multipliers (scaled).
        zN: ``(..., c_N)`` final rows. yN: ``(..., c_N)``.
        rung: ``(...,)`` int, the rung of the ρ ladder each path was on, or ``(..., n_axes)``
            each axis of a path after a decoupled solve (``solve_constrained(decouple=)``;
            a coupled solve takes their rounded mean, a decoupled one puts a path's rung on
            each of its axes); ``None``: the middle rung, ``Settings.rho``.
    """

    z: Array
    y: Array
    zN: Array
    yN: Array
    rung: Array | None = None


class ConstrainedSolution(NamedTuple):
    """Result of :func:`solve_constrained` (leading ``...`` = the batch of references).

    Attributes:
        x: ``(..., N+1, n)`` states. u: ``(..., N+1, m)`` controls, ``u_N = u_{N-1}``.
        y: ``(..., N+1, p)`` outputs ``D x``.
        iterations: ``(...,)`` ADMM iterations run.
        primal_residual, dual_residual: ``(...,)`` OSQP residuals at the end (scaled units).
        violation: ``(...,)`` largest bound violation, relative to the bound.
        feasible: ``(...,)`` bool: :func:`verdict` (converged and ``violation <=
            FEASIBLE_VIOLATION``; from :func:`time_scale` also within the deviation bound).
        status: ``(...,)`` int: ``SOLVED``, ``MAX_ITER``, ``PRIMAL_INFEASIBLE``, ``NON_FINITE``.
        warm: ``WarmStart`` for the next solve.
        scale: ``(...,)`` time-scaling factor applied (1 unless from :func:`time_scale`); the
            samples are ``scale * dt`` apart.
        reason: ``(...,)`` int, :func:`verdict`'s reason (``FEASIBLE`` or the failed part).
        polished: ``(...,)`` bool: the path stopped ``SOLVED`` on a polished solution
            (:mod:`lqtjax.constrained.polish`; of a decoupled solve: on at least one axis),
            not on an ADMM iterate.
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
    reason: Array
    polished: Array


def verdict(status: ArrayLike, violation: ArrayLike, deviation: ArrayLike | None = None,
            max_deviation: ArrayLike | None = None) -> tuple[Array, Array]:
    """The one definition of feasible, and which part failed.

    Args:
        status: ``(...,)`` solver status (``SOLVED``, ``MAX_ITER``, ...).
        violation: ``(...,)`` largest bound violation, relative to the bound.
        deviation: ``(...,)`` the path's deviation (e.g. :func:`path_deviation`), or None.
        max_deviation: ``()`` or ``(...,)`` its bound, or None (no deviation bound).

    Returns:
        ``feasible (...,)`` bool (converged, ``violation <= FEASIBLE_VIOLATION`` and, with a
        bound, ``deviation <= max_deviation``) and ``reason (...,)`` int: ``FEASIBLE`` or the
        first failed part (``NOT_CONVERGED``, ``INFEASIBLE``, ``NOT_FINITE``, ``OUT_OF_BOUNDS``,
        ``DEVIATES``; :data:`VERDICT_NAMES`). Works on NumPy and JAX arrays, under ``jit``.
    """
    status, violation = jnp.asarray(status), jnp.asarray(violation)
    bad_dev = jnp.zeros(status.shape, bool)
    if deviation is not None and max_deviation is not None:
        bad_dev = ~(jnp.asarray(deviation) <= jnp.asarray(max_deviation))
    reason = jnp.select(
        [status == MAX_ITER, status == PRIMAL_INFEASIBLE, status == NON_FINITE,
         status != SOLVED, ~(violation <= FEASIBLE_VIOLATION), bad_dev],
        [NOT_CONVERGED, INFEASIBLE, NOT_FINITE, NOT_CONVERGED, OUT_OF_BOUNDS, DEVIATES],
        FEASIBLE)
    return reason == FEASIBLE, reason.astype(jnp.int32)


def status_messages(status: ArrayLike, names: dict[int, str] = STATUS_NAMES) -> list[str]:
    """Readable names (``names``: code -> name) of the distinct status codes in ``status``."""
    return [names[int(s)] for s in np.unique(np.asarray(status))]


def check_limits(limits: Limits, n: int, m: int, N: int, batch: tuple) -> None:
    Cx, Cu = np.asarray(limits.Cx), np.asarray(limits.Cu)
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    c = Cx.shape[0] if Cx.ndim == 2 else -1
    if Cx.shape != (c, n) or Cu.shape != (c, m) or lo.shape[-1:] != (c,) or \
            hi.shape[-1:] != (c,):
        raise ValueError(f"limits must have Cx (c, {n}), Cu (c, {m}), lower (c,), upper (c,) "
                         f"(or (..., N or N+1, c) per step); got {Cx.shape}, {Cu.shape}, "
                         f"{lo.shape}, {hi.shape}")
    if c < 1:
        raise ValueError("limits must have at least one row, got 0")
    for name, b in (("lower", lo), ("upper", hi)):
        if b.ndim == 1:
            continue
        try:
            np.broadcast_shapes(b.shape[:-2], batch)
            ok = b.shape[-2] in (N, N + 1) and np.broadcast_shapes(b.shape[:-2], batch) == batch
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"limits.{name} per step must have shape (..., {N} or {N + 1}, "
                             f"{c}) (N = {N} steps, batch {batch}), got {b.shape}")
    lo, hi = np.broadcast_arrays(lo, hi)
    bad = np.isnan(lo) | np.isnan(hi) | (lo > hi)
    if np.any(bad):
        at = np.argwhere(bad)[:5]  # (row,) or (..., step, row) indices
        where = [int(i[0]) if len(i) == 1 else tuple(int(j) for j in i) for i in at]
        raise ValueError(f"limits need lower <= upper (no NaN); at {where} (index {bad.shape}) "
                         f"lower {lo[bad][:5].tolist()}, upper {hi[bad][:5].tolist()}")


def check_settings(settings: Settings) -> None:
    L, step = settings.rho_ladder, settings.rho_step
    if isinstance(L, bool) or not isinstance(L, int) or L < 1 or L % 2 == 0:
        raise ValueError(f"settings.rho_ladder must be a positive odd int, got {L!r}")
    if not step > 1:
        raise ValueError(f"settings.rho_step must be > 1, got {step!r}")
    if not settings.rho > 0:
        raise ValueError(f"settings.rho must be positive, got {settings.rho!r}")
    ce = settings.check_every
    for name in ("polish_start", "polish_every"):
        v = getattr(settings, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < ce or v % ce:
            raise ValueError(f"settings.{name} must be a positive multiple of check_every "
                             f"({ce}), got {v!r}")
    pw = settings.polish_warm
    if pw is not None and (isinstance(pw, bool) or not isinstance(pw, int) or pw < 0
                           or pw % ce):
        raise ValueError(f"settings.polish_warm must be None or a non-negative multiple of "
                         f"check_every ({ce}), got {pw!r}")
    if not settings.polish_sigma > 0:
        raise ValueError(f"settings.polish_sigma must be positive, got {settings.polish_sigma!r}")
    for name, least in (("polish_passes", 1), ("polish_refine", 0)):
        v = getattr(settings, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < least:
            raise ValueError(f"settings.{name} must be an int >= {least}, got {v!r}")


def cold_start(rows, B: int, N: int, dtype, settings: Settings = DEFAULT_SETTINGS,
               lanes: int = 1) -> WarmStart:
    """Zero splitting variables on the middle rung: ``rung (B,)``, or ``(B, lanes)`` per axis
    of a decoupled solve (``lanes > 1``)."""
    c, cN = rows.Cx.shape[0], rows.CN.shape[0]
    z = jnp.zeros((B, N, c), dtype)
    return WarmStart(z, z, jnp.zeros((B, cN), dtype), jnp.zeros((B, cN), dtype),
                     jnp.full((B,) if lanes == 1 else (B, lanes), middle_rung(settings),
                              jnp.int32))


def middle_rung(settings: Settings) -> int:
    """The ladder's rung of ``settings.rho`` (its middle)."""
    return settings.rho_ladder // 2


def check_warm(warm: WarmStart, B: int, N: int, rows, dtype, settings: Settings,
               lanes: int = 1) -> WarmStart:
    """``warm`` checked and reshaped per path; its rung ``(B,)`` for a coupled solve (the
    rounded mean of a decoupled solve's rungs per axis), ``(B, lanes)`` for a decoupled one
    (a coupled solve's rung on every axis)."""
    if not isinstance(warm, WarmStart):
        raise TypeError(f"warm_start must be a WarmStart (sol.warm), got {type(warm).__name__}")
    c, cN = rows.Cx.shape[0], rows.CN.shape[0]
    want = ((B, N, c), (B, N, c), (B, cN), (B, cN))
    out = []
    for name, a, shape in zip(WarmStart._fields[:4], warm[:4], want, strict=True):
        a = jnp.asarray(a, dtype)
        if a.size != int(np.prod(shape)):
            raise ValueError(f"warm_start.{name} must have {shape[1:]} per path for "
                             f"{B} paths, got shape {a.shape}")
        out.append(a.reshape(shape))
    rung = (jnp.full((B, 1), middle_rung(settings), jnp.int32) if warm.rung is None else
            jnp.clip(jnp.asarray(warm.rung, jnp.int32), 0, settings.rho_ladder - 1))
    per = rung.size // B if rung.size % B == 0 else 0
    if per < 1 or (lanes > 1 and per not in (1, lanes)):
        raise ValueError(f"warm_start.rung must have one entry per path ({B}) or per path and "
                         f"axis ({B} x {lanes}), got shape {jnp.shape(warm.rung)}")
    rung = rung.reshape(B, -1)
    if lanes > 1:
        return WarmStart(*out, jnp.broadcast_to(rung, (B, lanes)))
    if rung.shape[1] > 1:
        rung = jnp.round(jnp.mean(rung, axis=1, keepdims=True)).astype(jnp.int32)
    return WarmStart(*out, rung[:, 0])
