"""The search of :func:`lqtjax.constrained.segment_scale` (see :mod:`lqtjax.constrained.segments`):
the retimed waypoint lines, and the per-path pieces of a probe (its reference and bounds, its
verdict and blame, the next factors) driven either by one ``vmap`` of the whole search
(:func:`_search`) or probe by probe with the batch compacted (:func:`_search_lanes`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import ArrayLike

from lqtjax.constrained import lanes
from lqtjax.constrained.admm import _rhos
from lqtjax.constrained.factor import _factor
from lqtjax.constrained.iteration import _path_solve
from lqtjax.constrained.problem import verdict

__all__ = ["resample", "retime"]


def retime(times: ArrayLike, factors: ArrayLike) -> Array:
    """``t'_0 = t_0``, ``t'_{i+1} = t'_i + s_i (t_{i+1} - t_i)``: ``(..., W)`` from ``times (...,
    W)`` and ``factors (..., W-1)``."""
    times, factors = jnp.asarray(times), jnp.asarray(factors)
    d = factors * jnp.diff(times, axis=-1)
    return jnp.concatenate([times[..., :1], times[..., :1] + jnp.cumsum(d, axis=-1)], axis=-1)


def resample(times: ArrayLike, points: ArrayLike, dt: float, n_steps: int) -> Array:
    """Straight lines through timed waypoints on ``k dt``, ``k = 0..n_steps``: ``(N+1, p)``.

    The same lines as :func:`lqtjax.paths.waypoints.sample` (NumPy, on the host) in
    ``jax.numpy`` for one path (``vmap`` for a batch): the first point held before ``times[0]``,
    the last after ``times[-1]``; a repeated time (a padding knot) takes the later point.
    ``times (W,)`` nondecreasing, ``points (W, p)``, ``W >= 2``.
    """
    times, points = jnp.asarray(times), jnp.asarray(points)
    t = dt * jnp.arange(n_steps + 1, dtype=points.dtype)
    i = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
    span = times[i + 1] - times[i]
    frac = jnp.where(span > 0, (t - times[i]) / jnp.where(span > 0, span, 1.0), 1.0)
    frac = jnp.clip(frac, 0.0, 1.0)[:, None]
    return points[i] + frac * (points[i + 1] - points[i])


def _distances(y, w):
    """Per sample the distance of ``y (K, p)`` to the polyline through ``w (W, p)``, and the
    waypoint nearest to its closest point: ``(K,)``, ``(K,)`` int."""
    a, d = w[:-1], w[1:] - w[:-1]
    dd = jnp.sum(d * d, axis=-1)
    v = y[:, None, :] - a
    t = jnp.clip(jnp.sum(v * d, axis=-1) / jnp.where(dd > 0, dd, 1.0), 0.0, 1.0)  # (K, W-1)
    dist = jnp.sqrt(jnp.sum((v - t[..., None] * d) ** 2, axis=-1))
    j = jnp.argmin(dist, axis=-1)
    near = j + (jnp.take_along_axis(t, j[:, None], axis=1)[:, 0] > 0.5)
    return jnp.min(dist, axis=-1), near


_LOG_TOL = 1e-6  # a segment's bisection interval closes below this width in log s


def _setup(w, t, real, b, r_rest, s, dt, N, c_r):
    """One probe's reference and bounds at the factors ``s (S,)`` of one path: ``(r (N+1, p),
    bounds, tp (W,), k_end)`` (the rest rows on from ``k_end``)."""
    lo, hi, loN, hiN = b
    r_lo, r_hi = r_rest
    tp = retime(t, s)
    r = resample(tp, w, dt, N)
    k_end = jnp.ceil(tp[-1] / dt - 1e-9 * jnp.maximum(1.0, tp[-1] / dt))
    on = (jnp.arange(N) >= k_end)[:, None]
    b_lo = lo.at[:, -c_r:].set(jnp.where(on, r_lo, -jnp.inf))
    b_hi = hi.at[:, -c_r:].set(jnp.where(on, r_hi, jnp.inf))
    return r, (b_lo, b_hi, loN.at[-c_r:].set(r_lo), hiN.at[-c_r:].set(r_hi)), tp, k_end


def _judge(status, viol, x, D, w, md):
    """A probe's verdict (with the deviation bound), the segments it blames ``(S,)`` and its
    largest deviation."""
    dist, near = _distances(x @ D.T, w)
    ok = verdict(status, viol)[0] & (jnp.max(dist) <= md)
    far = (dist > md).astype(jnp.int32)
    hit = jnp.zeros((w.shape[0],), jnp.int32).at[near].max(far) > 0
    return ok, hit[:-1] | hit[1:], jnp.max(dist)


def _choose(j, c, real, steps, rounds):
    """Probe ``j``'s factors ``(S,)`` from the search state ``c = (lo1, hi1, lo_s, hi_s)``, and
    the open segments."""
    lo1, hi1, lo_s, hi_s = c
    phase1 = j <= steps
    open_ = real & (jnp.log(hi_s) - jnp.log(lo_s) > _LOG_TOL)
    mid2 = jnp.where(open_, jnp.sqrt(lo_s * hi_s), hi_s)
    s = jnp.where(j == 0, jnp.ones_like(hi_s), jnp.where(
        phase1, jnp.broadcast_to(jnp.sqrt(lo1 * hi1), hi_s.shape), mid2))
    return jnp.where(j == steps + rounds + 1, hi_s, jnp.where(real, s, 1.0)), open_


def _update(j, c, s, open_, ok, blamed, steps):
    """The search state after probe ``j`` at ``s`` (feasible ``ok``, blaming ``blamed``)."""
    lo1, hi1, lo_s, hi_s = c
    phase1 = j <= steps
    blamed = blamed & open_
    blamed = jnp.where(jnp.any(blamed), blamed, open_)
    lo1 = jnp.where(phase1 & ~ok, jnp.max(s), lo1)
    hi1 = jnp.where(phase1 & ok, jnp.max(s), hi1)
    hi_s = jnp.where(ok, s, hi_s)
    lo_s = jnp.where(phase1 | ok, lo_s, jnp.where(blamed, s, lo_s))
    return lo1, hi1, lo_s, hi_s


def _start_state(real, s_max, dt):
    S = real.shape[-1]
    return (jnp.ones_like(dt), s_max, jnp.ones((S,), dt.dtype), jnp.where(real, s_max, 1.0))


@jax.jit(static_argnames=("settings", "steps", "rounds", "N", "c_r"))
def _search(system, W, rows, dt, points, times, real, x0, tgtN, warm, md, s_max, rest,
            settings, steps, rounds, N, c_r):
    rho, rhoN = _rhos(system, W, rows, dt, settings, N)
    f = _factor(system, W, rows, rho, rhoN, dt, N)  # one factorisation: every probe, every path

    def one(w, t, real, x0, tgt, w0, lo, hi, loN, hiN, md, r_lo, r_hi):
        def probe(s, warm):
            r, bounds, tp, k_end = _setup(w, t, real, (lo, hi, loN, hiN), (r_lo, r_hi), s, dt,
                                          N, c_r)
            out, viol = _path_solve(f, rows, W, system.D, dt, settings, r, x0, tgt, warm,
                                    bounds)
            ok, blamed, dev = _judge(out.status, viol, out.x, system.D, w, md)
            return out, viol, ok, blamed, r, tp, k_end, dev

        def body(j, c):
            state, warm, _ = c
            s, open_ = _choose(j, state, real, steps, rounds)
            res = probe(s, warm)
            state = _update(j, state, s, open_, res[2], res[3], steps)
            warm = jax.tree.map(lambda a, b: jnp.where(res[2], a, b), res[0].warm, warm)
            return state, warm, res

        one_ = jnp.ones((S,), dt.dtype)
        shapes = jax.eval_shape(probe, one_, w0)  # the carry's last probe, never read before set
        init = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
        c = (_start_state(real, s_max, dt), w0, init)
        (_, hi1, _, hi_s), _, res = lax.fori_loop(0, steps + rounds + 2, body, c)
        return (hi_s, hi1, *res)

    S = points.shape[1] - 1
    bounds = (rows.lo, rows.hi, rows.loN, rows.hiN)
    return jax.vmap(one)(points, times, real, x0, tgtN, warm, *bounds, md, *rest)


@jax.jit(static_argnames=("settings", "N"))
def _shared_factor(system, W, rows, dt, settings, N):
    rho, rhoN = _rhos(system, W, rows, dt, settings, N)
    return jax.tree.map(lambda a: a[None], _factor(system, W, rows, rho, rhoN, dt, N))


@jax.jit(static_argnames=("steps", "rounds", "N", "c_r"))
def _before(j, state, points, times, real, bounds, rest, dt, steps, rounds, N, c_r):
    def one(state, w, t, real, b, r_rest):
        s, open_ = _choose(j, state, real, steps, rounds)
        return (s, open_, *_setup(w, t, real, b, r_rest, s, dt, N, c_r))

    return jax.vmap(one)(state, points, times, real, bounds, rest)


@jax.jit(static_argnames=("steps",))
def _after(j, state, s, open_, status, viol, x, D, points, md, new, warm, active, steps):
    def one(state, s, open_, status, viol, x, w, md, new, warm, active):
        ok, blamed, dev = _judge(status, viol, x, D, w, md)
        ok = ok & active
        warm = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, warm)
        moved = _update(j, state, s, open_, ok, blamed, steps)
        state = jax.tree.map(lambda a, b: jnp.where(active, a, b), moved, state)
        return state, warm, ok, dev

    return jax.vmap(one)(state, s, open_, status, viol, x, points, md, new, warm, active)


@jax.jit
def _keep(ok, new, old):
    return jax.tree.map(lambda a, b: jnp.where(ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, b),
                        new, old)


def _search_lanes(system, W, rows, dt, points, times, real, x0, tgtN, warm, md, s_max, rest,
                  settings, steps, rounds, N, c_r):
    """:func:`_search` with each probe a batched solve that compacts its lanes
    (:func:`lqtjax.constrained.lanes.solve_lanes`), the same probes and updates per path but
    two: the probe at ``s = 1`` (which moves the search only when feasible) comes after the
    common factor's halvings, only for the paths whose every halving was feasible, and the
    final re-solve at the kept factors is the kept probe's solution (a re-solve only for the
    paths of no feasible probe)."""
    f = _shared_factor(system, W, rows, dt, settings, N)
    bounds = (rows.lo, rows.hi, rows.loN, rows.hiN)
    state = jax.vmap(_start_state, in_axes=(0, None, None))(real, s_max, dt)
    B = points.shape[0]
    best, found = None, np.zeros((B,), bool)

    def probe(j, state, warm, best, active):
        jj = jnp.asarray(j, jnp.int32)
        s, open_, r, b, tp, k_end = _before(jj, state, points, times, real, bounds, rest, dt,
                                            steps, rounds, N, c_r)
        out, viol = lanes.solve_lanes(f, rows, W, system.D, dt, settings, r, x0, tgtN, warm, b,
                                      active=active)
        state, warm, ok, dev = _after(jj, state, s, open_, out.status, viol, out.x, system.D,
                                      points, md, out.warm, warm, jnp.asarray(active), steps)
        res = (out._replace(aa=None), viol, r, tp, k_end, dev)
        keep = jnp.asarray(active) & (ok | (j == steps + rounds + 1))
        return state, warm, (res if best is None else _keep(keep, res, best)), np.asarray(ok)

    everyone = np.ones((B,), bool)
    for j in range(1, steps + 1):
        state, warm, best, ok = probe(j, state, warm, best, everyone)
        found |= ok
    first = np.asarray(state[0]) == 1.0  # no halving infeasible (or none made): s = 1
    if first.any():
        state, warm, best, ok = probe(0, state, warm, best, first)
        found |= ok
    for j in range(steps + 1, steps + rounds + 1):
        state, warm, best, ok = probe(j, state, warm, best, everyone)
        found |= ok
    if (~found).any():  # no feasible probe: the solution at the kept (s_max) factors
        state, warm, best, _ = probe(steps + rounds + 1, state, warm, best, ~found)
    out, viol, r, tp, k_end, dev = best
    return state[3], state[1], out, viol, r, tp, k_end, dev
