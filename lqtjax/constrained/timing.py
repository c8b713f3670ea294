"""Time scaling: the smallest slow-down per path under which the limits hold."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import ArrayLike

from lqtjax.constrained import lanes
from lqtjax.constrained.admm import _bounds, _one_dt, _prepare, _rhos, _solution
from lqtjax.constrained.factor import _factor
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
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights


def time_scale(system: LinearSystem, weights: Weights, reference: ArrayLike, dt: float,
               limits: Limits, x0: ArrayLike | None = None, *, tol=1e-3,
               max_deviation: float | None = None, deviation: str = "time",
               s_max: float = 8.0, steps: int = 10,
               settings: Settings = DEFAULT_SETTINGS, compact: bool | None = None
               ) -> ConstrainedSolution:
    """Slow each path down by the smallest factor ``s >= 1`` that makes its timing feasible.

    The reference keeps its samples and its period becomes ``s dt`` (the path stretched in time
    by ``s``; resample the result at ``dt`` if needed). A timing is feasible when the
    constrained solve with the terminal rows of :func:`arrival` (at the last sample and at rest
    within ``tol`` at ``t_N``) is feasible by :func:`verdict` (converged, every bound held to
    ``FEASIBLE_VIOLATION``) and, if ``max_deviation`` is given, the deviation is at most
    ``max_deviation`` (``reason`` tells which part failed): with
    ``deviation="time"`` the time-aligned tracking error ``max_k |y_k - r_k|``, with
    ``deviation="path"`` the geometric one, ``max_k`` of the distance from ``y_k`` to the
    polyline through the samples ``r_0..r_N`` (a trajectory may lag its timing and still keep
    to the path: shorter factors for the same deviation; ``O(N^2 p)`` work per probe).
    ``s`` is found per path by bisection on ``log s`` in ``[1, s_max]``
    (``steps`` halvings, warm-started from the last feasible solve), so it is within a factor
    ``s_max**(2**-steps)`` above the smallest feasible factor if feasibility is monotone in
    ``s``. Paths infeasible even at ``s_max`` come back with ``scale = s_max`` and
    ``feasible = False``. Each probe is warm-started from the last feasible one (its ADMM
    variables and its rung of the ρ ladder).

    ``compact`` (default ``True`` unless ``settings.unrolled``) runs the search probe by probe
    on the host, each probe's ADMM through :func:`lqtjax.constrained.lanes.solve_lanes` (the
    batch in rounds, the finished paths left out of the next: under ``vmap`` a loop runs until
    its slowest path), one factorisation per distinct factor of a probe (paths of the same
    bisection history share their midpoints), and two probes fewer: ``s = 1`` is probed after
    the bisection and only for the paths whose every probe was feasible (the others cannot
    end at 1 when feasibility is monotone in ``s``), and the result is the last feasible
    probe's solution, not a re-solve at its factor (a solve at ``s_max`` only for the paths of
    no feasible probe). ``False``: the former search, one ``vmap`` of ``steps + 2`` probes.
    Both give the same factors where feasibility is monotone (``tests/constrained/
    test_lanes.py``); a solution may differ within the stopping tolerance (the kept probe
    against a warm re-solve at the same factor).

    Returns:
        :class:`ConstrainedSolution` at the chosen factor (``scale``, per path).
    """
    if not s_max >= 1:
        raise ValueError(f"s_max must be >= 1, got {s_max!r}")
    if not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps must be a non-negative int, got {steps!r}")
    if deviation not in ("time", "path"):
        raise ValueError(f"deviation must be 'time' or 'path', got {deviation!r}")
    check_settings(settings)
    geometric = deviation == "path"
    term = arrival(system, reference, tol)
    pr = _prepare(system, weights, reference, dt, limits, x0, term)
    B, N = pr.r.shape[0], pr.r.shape[1] - 1
    md = jnp.inf if max_deviation is None else max_deviation
    if compact is None:
        compact = not settings.unrolled
    with jax.default_matmul_precision("highest"):
        run = _scaled_lanes if compact else _scaled
        out, viol, s = run(pr.system, pr.W, pr.rows, jnp.asarray(dt, pr.dtype), pr.r, pr.x0,
                               pr.tgtN, cold_start(pr.rows, B, N, pr.dtype, settings),
                               jnp.asarray(md, pr.dtype), jnp.asarray(s_max, pr.dtype),
                               settings, steps, geometric)
    sol = _solution(out, viol, pr.system.D, pr.batch, s)
    dev = _deviation(sol.y, pr.r.reshape(sol.y.shape), geometric)
    ok, reason = verdict(sol.status, sol.violation, dev, md)
    return sol._replace(feasible=ok, reason=reason)


def _found(status, viol):
    """A feasible iterate was found (:func:`verdict` without the deviation)."""
    return verdict(status, viol)[0]


def path_deviation(y: ArrayLike, r: ArrayLike) -> Array:
    """``max_k`` of the distance from ``y_k`` to the polyline through ``r_0..r_N``: ``(...,)``.

    Args:
        y: ``(..., K, p)`` points.
        r: ``(..., N+1, p)`` the polyline's vertices (``N >= 1``).
    """
    y, r = jnp.asarray(y), jnp.asarray(r)
    a, d = r[..., :-1, :], r[..., 1:, :] - r[..., :-1, :]  # (..., N, p)
    dd = jnp.sum(d * d, axis=-1)

    def at(yk):  # (..., p) -> (...,)
        w = yk[..., None, :] - a
        t = jnp.clip(jnp.sum(w * d, axis=-1) / jnp.where(dd > 0, dd, 1.0), 0.0, 1.0)
        return jnp.min(jnp.sqrt(jnp.sum((w - t[..., None] * d) ** 2, axis=-1)), axis=-1)

    return jnp.max(lax.map(at, jnp.moveaxis(y, -2, 0)), axis=0)


def _deviation(y, r, geometric=False):
    if geometric:
        return path_deviation(y, r)
    return jnp.max(jnp.linalg.norm(y - r, axis=-1), axis=-1)


def _deviation_ok(y, r, md, geometric=False):
    return _deviation(y, r, geometric) <= md


@jax.jit(static_argnames=("settings", "steps", "geometric"))
def _scaled(system, W, rows, dt, r, x0, tgtN, warm, md, s_max, settings, steps, geometric):
    def one(r, x0, tgt, w0, b):
        def solve_at(sc, w):
            out, viol = _one_dt(system, W, rows, dt * sc, settings, r, x0, tgt, w, b)
            ok = _found(out.status, viol)
            return out, viol, ok & _deviation_ok(out.x @ system.D.T, r, md, geometric)

        _, _, ok1 = solve_at(jnp.ones_like(dt), w0)

        def bisect(_, c):
            lo, hi, w = c
            mid = jnp.sqrt(lo * hi)
            out, _, ok = solve_at(mid, w)
            w = jax.tree.map(lambda a, b: jnp.where(ok, a, b), out.warm, w)
            return jnp.where(ok, lo, mid), jnp.where(ok, mid, hi), w

        _, hi, w = lax.fori_loop(0, steps, bisect, (jnp.ones_like(dt), s_max, w0))
        s = jnp.where(ok1, 1.0, hi)
        out, viol, _ = solve_at(s, w)
        return out, viol, s

    return jax.vmap(one)(r, x0, tgtN, warm, _bounds(rows))


@jax.jit(static_argnames=("settings", "N"))
def _factors_at(system, W, rows, dt, sc, settings, N):
    """One factorisation (the ρ ladder at ``sc dt``) per factor ``sc (V,)``: leading axis V."""
    def one(sc):
        rho, rhoN = _rhos(system, W, rows, dt * sc, settings, N)
        return _factor(system, W, rows, rho, rhoN, dt * sc, N)

    return jax.vmap(one)(sc)


@jax.jit(static_argnames=("geometric",))
def _judge(status, viol, x, D, r, md, active, geometric):
    return _found(status, viol) & _deviation_ok(x @ D.T, r, md, geometric) & active


@jax.jit
def _keep(ok, new, old):
    return jax.tree.map(lambda a, b: jnp.where(ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, b),
                        new, old)


def _scaled_lanes(system, W, rows, dt, r, x0, tgtN, warm, md, s_max, settings, steps,
                  geometric):
    """:func:`_scaled`'s bisection with every probe a batched solve that compacts its lanes
    (:func:`lqtjax.constrained.lanes.solve_lanes`), one factorisation per distinct factor of
    the probe (the bisection's midpoints are shared by the paths of the same history), the
    solution of the last feasible probe kept (no re-solve at the end), and ``s = 1`` probed
    last, only for the paths whose every probe was feasible (and ``s_max`` for those of none)."""
    B, N = r.shape[0], r.shape[1] - 1
    bounds, menu = _bounds(rows), lanes.sizes(B, 1)

    def solve_at(sc, w, active):
        sc_np = np.asarray(sc)
        vals, inv = np.unique(sc_np[active], return_inverse=True)
        V = min(v for v in menu if v >= vals.size)
        f = _factors_at(system, W, rows, dt, jnp.asarray(np.resize(vals, V), dt.dtype),
                        settings, N)
        index = np.zeros((B,), np.int32)
        index[active] = inv.ravel()
        sc = jnp.asarray(sc_np, dt.dtype)
        out, viol = lanes.solve_lanes(f, rows, W, system.D, dt * sc, settings, r, x0, tgtN, w,
                                      bounds, f_index=index, active=active)
        ok = _judge(out.status, viol, out.x, system.D, r, md, jnp.asarray(active), geometric)
        return (out._replace(aa=None), viol), ok

    def merge(ok, new, best):
        return new if best is None else _keep(ok, new, best)

    everyone = np.ones((B,), bool)
    lo, hi = jnp.ones((B,), dt.dtype), jnp.broadcast_to(s_max, (B,))
    w, best, found = warm, None, np.zeros((B,), bool)
    for _ in range(steps):
        mid = jnp.sqrt(lo * hi)
        res, ok = solve_at(mid, w, everyone)
        w, best = _keep(ok, res[0].warm, w), merge(ok, res, best)
        lo, hi = jnp.where(ok, lo, mid), jnp.where(ok, mid, hi)
        found |= np.asarray(ok)
    ok1 = jnp.zeros((B,), bool)
    first = np.asarray(lo) == 1.0  # every probe feasible (or none made): try s = 1
    if first.any():
        res, ok1 = solve_at(jnp.ones((B,), dt.dtype), w, first)
        best = merge(ok1, res, best)
    last = ~np.asarray(ok1) & ~found  # no feasible probe: the solution at s_max
    if last.any():
        res, _ = solve_at(hi, w, last)
        best = merge(jnp.asarray(last), res, best)
    return *best, jnp.where(ok1, 1.0, hi)
