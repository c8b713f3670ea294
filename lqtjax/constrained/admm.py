"""The ADMM solve of the constrained LQT: scaled rows, one shared Riccati factorisation, the
OSQP iteration per path, batched (see the package docstring)."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import ArrayLike

from lqtjax.constrained import anderson, axes, polish
from lqtjax.constrained.factor import _costates, _factor, _lq, _Rows, _rows, row_curvatures
from lqtjax.constrained.problem import (
    DEFAULT_SETTINGS,
    MAX_ITER,
    NON_FINITE,
    PRIMAL_INFEASIBLE,
    SOLVED,
    ConstrainedSolution,
    Limits,
    Settings,
    Terminal,
    WarmStart,
    check_limits,
    check_settings,
    check_warm,
    cold_start,
    verdict,
)
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights, as_matrices

__all__ = ["row_curvatures", "solve_constrained"]

# Polishing's multiplier refinements per factorisation where the penalty is capped (float32,
# sigma ~87 instead of polish_sigma = 1e6). On experiments/limits_convergence.py's triple
# integrator, 2 axes, 2x speed, N = 100, float32, the 3 refinements of the default left the
# active final rows (k = N, nearly parallel to the stage rows at N - 1) 1e-3 off their bounds,
# 5x the primal tolerance: those paths' attempts failed and the ADMM finished them (99th
# percentile 1476 iterations; 10 refinements: 507; 20: 150). Refining only the last candidate
# 20 times (the passes at 3) was worse (1476, polished share 0.94 -> 0.72): the exact
# multipliers of a settled but wrong active set have wrong signs that the biased ones hid; the
# passes need them to correct the set. float64 is unchanged (experiments/README.md)
CAPPED_REFINE = 20


def _pack(f, w: WarmStart) -> Array:
    """The ADMM's fixed-point variable of one path, ``ζ = z + y/ρ`` as a vector ``(d,)``: after
    a projection step ``z = Π(ζ)`` and ``y/ρ = ζ - Π(ζ)`` (Douglas-Rachford form), so ζ alone is
    the state of the iteration."""
    rho, rhoN = f.rho[w.rung], f.rhoN[w.rung]
    return jnp.concatenate([(w.z + w.y / rho).ravel(), w.zN + w.yN / rhoN])


def _unpack(f, rows, xi: Array, like: WarmStart) -> WarmStart:
    rho, rhoN = f.rho[like.rung], f.rhoN[like.rung]
    a = like.z.size
    zeta, zetaN = xi[:a].reshape(like.z.shape), xi[a:]
    z, zN = jnp.clip(zeta, rows.lo, rows.hi), jnp.clip(zetaN, rows.loN, rows.hiN)
    return WarmStart(z, rho * (zeta - z), zN, rhoN * (zetaN - zN), like.rung)


class _Iterate(NamedTuple):
    warm: WarmStart  # unbatched inside the path solve (its rung: the ρ in use)
    x: Array
    u: Array
    it: Array
    status: Array  # -1 while running
    prim: Array
    dual: Array
    aa: anderson.Memory
    scales: Array  # (2,) the primal and dual scales of the last check (see _check)
    polished: Array  # () bool: the iterate is a verified polished solution (polish.py)


def _admm_step(f, rows, alpha, ref, warm):
    """One OSQP iteration: the w-step (an LQ solve on the shared factor's rung ``warm.rung``),
    then z and y."""
    qx_ref, qN_ref, x0, tgtN = ref
    rho, rhoN = f.rho[warm.rung], f.rhoN[warm.rung]
    v, vN = warm.z - warm.y / rho, warm.zN - warm.yN / rhoN
    qx = qx_ref - (rho * v) @ rows.Cx
    qu = -(rho * v) @ rows.Cu
    qN = qN_ref - rows.CN.T @ (rhoN * (vN + tgtN))
    x, u = _lq(f, x0, qx, qu, qN, warm.rung)
    zt = x[:-1] @ rows.Cx.T + u @ rows.Cu.T
    ztN = rows.CN @ x[-1] - tgtN
    zr, zrN = alpha * zt + (1 - alpha) * warm.z, alpha * ztN + (1 - alpha) * warm.zN
    z = jnp.clip(zr + warm.y / rho, rows.lo, rows.hi)
    zN = jnp.clip(zrN + warm.yN / rhoN, rows.loN, rows.hiN)
    new = WarmStart(z, warm.y + rho * (zr - z), zN, warm.yN + rhoN * (zrN - zN), warm.rung)
    return new, x, u, zt, ztN


def _inf(a):
    return jnp.max(jnp.abs(a), initial=0.0)


def _support(d, lo, hi):
    return jnp.sum(jnp.where(d > 0, hi * d, 0.0) + jnp.where(d < 0, lo * d, 0.0))


def _check(f, rows, W, D, dt, s: Settings, r, old, new, x, u, zt, ztN, share=None):
    """OSQP residuals and the primal infeasibility certificate after one step ``old -> new``.

    Returns ``(prim, dual, status, balance, scales)`` with status -1 (continue), SOLVED,
    PRIMAL_INFEASIBLE or NON_FINITE, ``balance`` OSQP's ρ update factor
    ``sqrt((prim / its scale) / (dual / its scale))`` and ``scales (2,)`` the primal and dual
    scales. The dual residual is the reduced gradient of the Lagrangian in u (one reverse scan
    of the costate, three columns: cost, multipliers, multiplier step). ``share`` maps the two
    scales to those of the stopping test (an axis of a decoupled solve: the path's, the largest
    over its axes); the ρ update keeps its own.
    """
    prim = jnp.maximum(_inf(zt - new.z), _inf((ztN - new.zN) * rows.relN))  # bound-relative
    e = r - x @ D.T
    dy, dyN = new.y - old.y, new.yN - old.yN
    a = jnp.stack([-dt * e[:-1] @ (D.T @ W.Q).T, new.y @ rows.Cx, dy @ rows.Cx], axis=-1)
    b = jnp.stack([dt * u @ W.P.T, new.y @ rows.Cu, dy @ rows.Cu], axis=-1)
    aN = jnp.stack([-D.T @ W.S @ e[-1], rows.CN.T @ new.yN, rows.CN.T @ dyN], axis=-1)
    g = _costates(f, a, b, aN)
    gf, gy, gd = g[..., 0], g[..., 1], g[..., 2]
    dual = _inf(gf + gy)
    scale_p = jnp.maximum(jnp.maximum(_inf(zt), _inf(ztN)), jnp.maximum(_inf(new.z), _inf(new.zN)))
    # OSQP's eps_abs + eps_rel max(|Px|, |q|, |A'y|) in the reduced space, both parts relative
    # (an absolute part would need a unit of the cost gradient)
    Pu = dt * u @ W.P.T
    scale_d = jnp.maximum(jnp.maximum(_inf(Pu), _inf(gf - Pu)), _inf(gy))
    test_p, test_d = (scale_p, scale_d) if share is None else share(scale_p, scale_d)
    eps_p = s.eps_abs + s.eps_rel * test_p
    eps_d = s.eps_dual * test_d
    # certificate: A_u' dy ~ 0 and (hi - c0)' dy+ + (lo - c0)' dy- < 0, c0 = z(u = 0)
    nd = jnp.maximum(_inf(dy), _inf(dyN))
    c0dy = jnp.sum(dy * zt) + jnp.sum(dyN * ztN) - jnp.sum(gd * u)
    supp = _support(dy, rows.lo, rows.hi) + _support(dyN, rows.loN, rows.hiN) - c0dy
    infeasible = (nd > 0) & (_inf(gd) <= s.eps_pinf * nd) & (supp < -s.eps_pinf * nd)
    finite = jnp.all(jnp.isfinite(x)) & jnp.isfinite(prim) & jnp.isfinite(dual)
    status = jnp.where(~finite, NON_FINITE, jnp.where(
        (prim <= eps_p) & (dual <= eps_d), SOLVED, jnp.where(infeasible, PRIMAL_INFEASIBLE, -1)))
    tiny = jnp.finfo(prim.dtype).tiny
    balance = jnp.sqrt((prim / jnp.maximum(scale_p, tiny) + tiny)
                       / (dual / jnp.maximum(scale_d, tiny) + tiny))
    return prim, dual, status.astype(jnp.int32), balance, jnp.stack([scale_p, scale_d])


def _path_solve(f, rows, W, D, dt, s: Settings, r, x0, tgtN, warm: WarmStart, bounds,
                axis_name=None):
    """ADMM for one reference ``r (N+1, p)`` and its bounds ``(lo (N, c), hi, loN (c_N,),
    hiN)``; returns ``(_Iterate, violation)``. With ``axis_name`` (one axis of a decoupled
    path, vmapped under that name) the stopping test is the path's: its scales the largest
    over the path's axes (:func:`_peers`)."""
    rows = rows._replace(lo=bounds[0], hi=bounds[1], loN=bounds[2], hiN=bounds[3])
    ref = (-dt * r[:-1] @ (D.T @ W.Q).T, -D.T @ W.S @ r[-1], x0, tgtN)

    def inner(_, carry):
        w, aa = carry
        new = _admm_step(f, rows, s.alpha, ref, w)[0]
        if not s.anderson:
            return new, aa
        weight = jnp.concatenate([jnp.broadcast_to(f.rho[w.rung], w.z.shape).ravel(),
                                  f.rhoN[w.rung]])
        nxt, aa = anderson.step(aa, _pack(f, w), _pack(f, new), weight)
        return _unpack(f, rows, nxt, w), aa

    def outer(c: _Iterate) -> _Iterate:
        w, aa = lax.fori_loop(0, s.check_every - 1, inner, (c.warm, c.aa))
        new, x, u, zt, ztN = _admm_step(f, rows, s.alpha, ref, w)
        share = None if axis_name is None else partial(_peers, c, axis_name)
        prim, dual, st, balance, sc = _check(f, rows, W, D, dt, s, r, w, new, x, u, zt, ztN,
                                             share)
        it = c.it + s.check_every
        st = jnp.where((st < 0) & (it >= s.max_iter), MAX_ITER, st).astype(jnp.int32)
        # OSQP's adaptive ρ, snapped to the ladder: the nearest rung to ρ * balance
        step = jnp.round(jnp.log(balance) / np.log(s.rho_step)).astype(jnp.int32)
        move = (st < 0) & jnp.isfinite(balance)
        move = move & (jnp.abs(jnp.log(balance)) > np.log(s.rho_tolerance))
        move = move & ((c.it // s.check_every) % s.adapt_every == 0)
        step = jnp.where(move, step, 0)
        rung = jnp.clip(new.rung + step, 0, f.rho.shape[0] - 1).astype(jnp.int32)
        aa = jax.tree.map(lambda a, b: jnp.where(rung != new.rung, a, b), anderson.reset(aa), aa)
        return _Iterate(new._replace(rung=rung), x, u, it, st, prim, dual, aa, sc, c.polished)

    N, n, m = r.shape[0] - 1, x0.shape[0], rows.Cu.shape[1]
    dtype = x0.dtype
    init = _Iterate(warm, jnp.zeros((N + 1, n), dtype), jnp.zeros((N, m), dtype),
                    jnp.zeros((), jnp.int32), -jnp.ones((), jnp.int32),
                    jnp.asarray(jnp.inf, dtype), jnp.asarray(jnp.inf, dtype),
                    anderson.empty(max(s.anderson, 1), _pack(f, warm).shape[0], dtype),
                    jnp.zeros((2,), dtype), jnp.zeros((), bool))
    if s.unrolled:
        def body(c, _):
            new = outer(c)
            return jax.tree.map(lambda a, b: jnp.where(c.status < 0, b, a), c, new), None

        out, _ = lax.scan(body, init, None, length=-(-s.max_iter // s.check_every))
    elif not s.polish:
        out = lax.while_loop(lambda c: c.status < 0, outer, init)
    else:
        attempt = partial(_polished, f, rows, W, D, dt, s, r, ref, axis_name)

        def round_(c: _Iterate) -> _Iterate:
            # ADMM checks up to the next polishing point, then one polishing attempt (a round,
            # not a lax.cond per check: under vmap a cond runs both branches on every check)
            until = jnp.where(c.it < s.polish_start, s.polish_start, c.it + s.polish_every)
            c = lax.while_loop(lambda d: (d.status < 0) & (d.it < until), outer, c)
            return attempt(c)

        out = lax.while_loop(lambda c: c.status < 0, round_, init)
    zt = out.x[:-1] @ rows.Cx.T + out.u @ rows.Cu.T
    ztN = rows.CN @ out.x[-1] - tgtN
    viol = jnp.maximum(
        _inf(jnp.maximum(jnp.maximum(rows.lo - zt, zt - rows.hi), 0.0)),
        _inf(jnp.maximum(jnp.maximum(rows.loN - ztN, ztN - rows.hiN), 0.0) * rows.relN))
    return out, viol


def _polished(f, rows, W, D, dt, s: Settings, r, ref, axis_name, c: _Iterate) -> _Iterate:
    """One polishing attempt (:mod:`lqtjax.constrained.polish`) on a running path: the
    candidate replaces the iterate, ``SOLVED``, when it meets the stopping rule of
    :func:`_check` (the same tolerances and scales, the path's with ``axis_name``); else the
    iterate is returned unchanged."""
    mid = s.rho_ladder // 2
    unit, unitN = f.rho[mid] / s.rho, f.rhoN[mid] / s.rho
    sigma = min(s.polish_sigma, 0.03 / np.sqrt(np.finfo(c.x.dtype).eps))  # ~87 in float32
    # where the penalty is capped (float32) each refinement removes less of its bias, least on
    # nearly parallel active rows (the final rows at N beside the stage rows at N - 1): at
    # least CAPPED_REFINE refinements there (float64 keeps polish_refine)
    refine = s.polish_refine if sigma >= s.polish_sigma else max(s.polish_refine, CAPPED_REFINE)
    cand = polish.polish(f, rows, W, D, dt, ref, c.warm, unit, unitN, sigma, refine,
                         s.polish_passes)
    share = None if axis_name is None else partial(_peers, c, axis_name)
    prim, dual, st, _, sc = _check(f, rows, W, D, dt, s, r, cand.warm, cand.warm, cand.x,
                                   cand.u, cand.zt, cand.ztN, share)
    ok = (c.status < 0) & (st == SOLVED)
    new = c._replace(warm=cand.warm, x=cand.x, u=cand.u, status=jnp.asarray(SOLVED, jnp.int32),
                     prim=prim, dual=dual, scales=sc, polished=jnp.ones((), bool))
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, c)


def _peers(c: _Iterate, axis_name, scale_p, scale_d):
    """The path's scales: the largest over the axes named ``axis_name``, each axis that has
    stopped at its scales of its last check (a finished lane of a batched loop still runs)."""
    own = jnp.where(c.status < 0, jnp.stack([scale_p, scale_d]), c.scales)
    top = lax.pmax(jnp.where(jnp.isfinite(own), own, 0.0), axis_name)
    return top[0], top[1]


def _solution(out: _Iterate, viol, D, batch, scale) -> ConstrainedSolution:
    u = jnp.concatenate([out.u, out.u[:, -1:]], axis=1)
    sh = lambda a: a.reshape(batch + a.shape[1:])  # noqa: E731
    feasible, reason = verdict(out.status, viol)
    return ConstrainedSolution(
        x=sh(out.x), u=sh(u), y=sh(out.x @ D.T), iterations=sh(out.it),
        primal_residual=sh(out.prim), dual_residual=sh(out.dual), violation=sh(viol),
        feasible=sh(feasible), status=sh(out.status),
        warm=jax.tree.map(sh, out.warm), scale=sh(jnp.broadcast_to(scale, out.it.shape)),
        reason=sh(reason), polished=sh(out.polished))


def _bounds(rows: _Rows):
    return rows.lo, rows.hi, rows.loN, rows.hiN


def _one_dt(system, W, rows, dt, settings, r, x0, tgtN, warm, bounds):
    rho, rhoN = _rhos(system, W, rows, dt, settings, r.shape[0] - 1)
    f = _factor(system, W, rows, rho, rhoN, dt, r.shape[0] - 1)
    return _path_solve(f, rows, W, system.D, dt, settings, r, x0, tgtN, warm, bounds)


def _rhos(system, W, rows, dt, settings, N):
    """The ladder of per-row ADMM steps ``(L, c)``, ``(L, c_N)``: rung ``i`` is
    ``settings.rho * rho_step**(i - L // 2) / (a' H^-1 a)`` (:func:`row_curvatures`)."""
    kc, kN = row_curvatures(system, W, rows, dt, N)
    tiny = jnp.finfo(kc.dtype).tiny
    L = settings.rho_ladder
    ladder = settings.rho * settings.rho_step ** (np.arange(L) - L // 2)
    ladder = jnp.asarray(ladder, kc.dtype)[:, None]
    rhoN = ladder / jnp.maximum(kN, tiny) * jnp.where(rows.termN > 0, settings.rho_terminal, 1.0)
    return ladder / jnp.maximum(kc, tiny), rhoN


@jax.jit(static_argnames=("settings",))
def _core(system, W, rows, dt, r, x0, tgtN, warm, settings):
    rho, rhoN = _rhos(system, W, rows, dt, settings, r.shape[1] - 1)
    f = _factor(system, W, rows, rho, rhoN, dt, r.shape[1] - 1)  # shared by the batch
    run = lambda r, x0, t, w, b: _path_solve(f, rows, W, system.D, dt,  # noqa: E731
                                             settings, r, x0, t, w, b)
    return jax.vmap(run)(r, x0, tgtN, warm, _bounds(rows))


@jax.jit(static_argnames=("settings", "shared"))
def _core_axes(system, W, rows, dt, r, x0, tgtN, warm, settings, shared):
    """:func:`_core` for a group of ``K`` axes (:mod:`lqtjax.constrained.axes`): matrices
    ``(K, ...)`` (``shared``: all equal, one factorisation), per-lane arrays ``(K, B, ...)``.
    Each axis runs its own ADMM (rung, iterations) under its path's stopping test; returns
    ``(_Iterate, violation)`` with a leading ``(K, B)``."""
    N = r.shape[2] - 1

    def factor(system, W, rows):
        rho, rhoN = _rhos(system, W, rows, dt, settings, N)
        return _factor(system, W, rows, rho, rhoN, dt, N)

    bounds, rows = _bounds(rows), rows._replace(lo=None, hi=None, loN=None, hiN=None)
    if shared:
        system, W, rows = jax.tree.map(lambda a: a[0], (system, W, rows))
        f, ax = factor(system, W, rows), None
    else:
        f, ax = jax.vmap(factor)(system, W, rows), 0

    def run(f, rows, W, D, r, x0, t, w, b):
        return _path_solve(f, rows, W, D, dt, settings, r, x0, t, w, b, axis_name="axes")

    lane = (0, 0, 0, 0, 0)
    per_axis = jax.vmap(run, in_axes=(ax, ax, ax, ax, *lane), axis_name="axes")
    per_path = jax.vmap(per_axis, in_axes=(None, None, None, None, *(1,) * 5), out_axes=1)
    return per_path(f, rows, W, system.D, r, x0, tgtN, warm, bounds)


def _solve_axes(pr, split: axes.Plan, warm: WarmStart, dt, settings):
    """The decoupled solve: each group of axes through :func:`_core_axes`, then merged."""
    results = []
    for g in split.groups:
        sys_g, W_g, rows_g, r, x0, tgtN, w = axes.split(g, pr.system, pr.W, pr.rows, pr.r,
                                                        pr.x0, pr.tgtN, warm)
        shared = axes.identical((sys_g, W_g, rows_g._replace(lo=None, hi=None, loN=None,
                                                             hiN=None)))
        results.append(_core_axes(sys_g, W_g, rows_g, dt, r, x0, tgtN, w, settings, shared))
    return axes.merge(split, results)


class _Prepared(NamedTuple):
    system: LinearSystem
    W: Weights
    rows: _Rows
    r: Array  # (B, N+1, p)
    x0: Array  # (B, n)
    tgtN: Array  # (B, c_N) scaled
    batch: tuple
    dtype: object


def _prepare(system, weights, reference, dt, limits, x0, terminal) -> _Prepared:
    if not isinstance(system, LinearSystem):
        raise TypeError(f"system must be an lqtjax.LinearSystem, got {type(system).__name__}")
    if not isinstance(limits, Limits):
        raise TypeError(f"limits must be a constrained.Limits, got {type(limits).__name__}")
    if terminal is not None and not isinstance(terminal, Terminal):
        raise TypeError(f"terminal must be a constrained.Terminal or None, got "
                        f"{type(terminal).__name__}")
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not dt > 0:
        raise ValueError(f"dt must be a positive float, got {dt!r}")
    reference = jnp.asarray(reference)
    dtype = jnp.result_type(reference, *system, float)
    system = LinearSystem(*(jnp.asarray(a, dtype) for a in system))
    n, m, p = system.n_states, system.n_inputs, system.n_outputs
    if reference.ndim < 2 or reference.shape[-1] != p or reference.shape[-2] < 2:
        raise ValueError(f"reference must have shape (..., N+1, {p}) with N >= 1 (D is "
                         f"{p}x{n}), got {reference.shape}")
    batch = reference.shape[:-2]
    check_limits(limits, n, m, reference.shape[-2] - 1, batch)
    W = as_matrices(weights, p, m, dtype)
    B = int(np.prod(batch, dtype=int))
    r = reference.astype(dtype).reshape((B, *reference.shape[-2:]))
    x0 = jnp.zeros((n,), dtype) if x0 is None else jnp.asarray(x0, dtype)
    if x0.shape[-1:] != (n,):
        raise ValueError(f"x0 must have shape (..., {n}), got {x0.shape}")
    x0 = jnp.broadcast_to(x0, (*batch, n)).reshape(B, n)
    rows = _rows(limits, terminal, n, dtype, r.shape[1] - 1, batch)
    c_lim = rows.CN.shape[0] - (0 if terminal is None else terminal.C.shape[0])
    tgt = jnp.zeros((B, c_lim), dtype)
    if terminal is not None:
        t = terminal.C.shape[0]
        target = jnp.asarray(terminal.target, dtype)
        if target.shape[-1:] != (t,):
            raise ValueError(f"terminal.target must have shape (..., {t}), got {target.shape}")
        target = jnp.broadcast_to(target, (*batch, t)).reshape(B, t) / rows.sN[c_lim:]
        tgt = jnp.concatenate([tgt, target], axis=1)
    return _Prepared(system, W, rows, r, x0, tgt, batch, dtype)


def solve_constrained(system: LinearSystem, weights: Weights, reference: ArrayLike, dt: float,
                      limits: Limits, x0: ArrayLike | None = None, *,
                      terminal: Terminal | None = None, warm_start: WarmStart | None = None,
                      settings: Settings = DEFAULT_SETTINGS,
                      decouple: bool | str = False) -> ConstrainedSolution:
    """Discrete (ZOH) LQT under box limits, by ADMM on one shared Riccati factorisation.

    Args:
        system: ``LinearSystem`` ``A (n, n)``, ``B (n, m)``, ``D (p, n)``.
        weights: ``Weights(Q, P, S)`` as for :func:`lqtjax.solve` (the discrete cost ``J_d``).
        reference: ``(..., N+1, p)`` samples ``dt`` apart; leading axes are a batch.
        dt: sample period [s].
        limits: :class:`Limits` (see :func:`derivative_limits`).
        x0: ``(n,)`` or ``(..., n)`` initial states; default zeros.
        terminal: optional :class:`Terminal` rows at ``t_N`` (see :func:`arrival`).
        warm_start: ``sol.warm`` of a previous solve of the same shapes (decoupled or not).
        settings: :class:`Settings`.
        decouple: ``False`` (default), ``"auto"`` or ``True``. A problem that separates into
            independent axes (:mod:`lqtjax.constrained.axes`: the blocks of
            :func:`lqtjax.core.decouple.find_blocks`, a chain of integrators per axis with
            diagonal weights, and every limit and terminal row within one block) is solved
            as one ADMM per axis, the axes as extra lanes of the batch: each axis has its own
            ρ rung and stopping test, the Riccati work drops from ``O((n_b K)^3)`` to
            ``K O(n_b^3)`` a step. ``"auto"`` does so when the structure (plant, weights,
            ``limits.Cx``/``Cu``, ``terminal.C``) is concrete and separates, and otherwise
            solves coupled, unchanged (so also under ``jit`` with a traced plant or traced
            rows); ``True`` raises a ``ValueError`` saying why a problem does not separate;
            ``False`` always solves coupled. The result is that of the full problem either way
            (both converge to the same QP optimum within the tolerances): ``status`` the worst
            over the axes (``NON_FINITE`` > ``PRIMAL_INFEASIBLE`` > ``MAX_ITER`` > ``SOLVED``),
            ``iterations``, the residuals and ``violation`` the largest; ``warm.rung`` is
            ``(..., n_axes)`` (one rung per axis; a coupled solve takes their rounded mean).
            Not the default: on a 2-core CPU it is not faster yet (0.57x at B = 1, 0.74x at
            B = 64; the batch waits for its slowest lane; ``experiments/bench_limits.py``).

    Returns:
        :class:`ConstrainedSolution`, batch shape that of ``reference``.
    """
    if not isinstance(settings, Settings):
        raise TypeError(f"settings must be a constrained.Settings, got {type(settings).__name__}")
    axes.check_decouple(decouple)
    pr = _prepare(system, weights, reference, dt, limits, x0, terminal)
    B, N = pr.r.shape[0], pr.r.shape[1] - 1
    check_settings(settings)
    split = axes.choose(pr.system, weights, limits, terminal, decouple)
    lanes = 1 if split is None else split.n_blocks
    warm = (cold_start(pr.rows, B, N, pr.dtype, settings, lanes) if warm_start is None
            else check_warm(warm_start, B, N, pr.rows, pr.dtype, settings, lanes))
    dt_ = jnp.asarray(dt, pr.dtype)
    with jax.default_matmul_precision("highest"):
        if split is None:
            out, viol = _core(pr.system, pr.W, pr.rows, dt_, pr.r, pr.x0, pr.tgtN, warm,
                              settings)
        else:
            out, viol = _solve_axes(pr, split, warm, dt_, settings)
    return _solution(out, viol, pr.system.D, pr.batch, jnp.ones((), pr.dtype))
