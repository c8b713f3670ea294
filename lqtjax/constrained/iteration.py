"""One path's ADMM iteration (the OSQP step on the shared factor's rung, the residuals and
the stopping rule, the ρ update, Anderson acceleration, the polishing rounds) and its loop,
resumable from an iterate (:func:`_path_solve`; :mod:`lqtjax.constrained.admm` runs it
batched, :mod:`lqtjax.constrained.lanes` in pieces)."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from lqtjax.constrained import anderson, polish
from lqtjax.constrained.factor import _costates, _lq
from lqtjax.constrained.problem import (
    MAX_ITER,
    NON_FINITE,
    PRIMAL_INFEASIBLE,
    SOLVED,
    Settings,
    WarmStart,
)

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
# Iterative-refinement steps of each polishing solve (polish._correct) per dtype: float64's
# Riccati solves meet the stopping rule; float32's of a long horizon do not (the long fuzz
# draw double integrator, 2 axes, N = 2000, seed 4: the candidates on the optimum's own active
# set 1.4-17x the dual tolerance, and the ADMM frozen at a float32 fixed point of the same
# accuracy: max_iter), one step brings them under it (experiments/README.md)
CORRECT_BELOW_FLOAT64 = 1


def _corrections(dtype) -> int:
    """Refinement steps of the polishing solves in ``dtype``: 0 in float64, else
    ``CORRECT_BELOW_FLOAT64``."""
    return 0 if np.finfo(dtype).eps < 1e-10 else CORRECT_BELOW_FLOAT64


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
    attempts: Array  # () int32: polishing attempts made while running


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


def _parts(f, rows, W, D, dt, s: Settings, r, x0, tgtN, bounds, axis_name=None):
    """The loop of one path's ADMM (:func:`_path_solve`) in pieces: ``(rows, outer, round_,
    violation)``, ``rows`` with the path's bounds, ``outer`` one check (``check_every``
    iterations, the residuals, the ρ update), ``round_`` one round (with polishing: checks up
    to the next polishing point, then one attempt; without: one check) and ``violation`` the
    largest bound violation of an iterate. The one definition of the loop: the plain solve
    runs rounds until every check stops it, :mod:`lqtjax.constrained.lanes` a few at a time."""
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
        return _Iterate(new._replace(rung=rung), x, u, it, st, prim, dual, aa, sc, c.polished,
                        c.attempts)

    if s.polish:
        attempt = partial(_polished, f, rows, W, D, dt, s, r, ref, axis_name)

        def round_(c: _Iterate) -> _Iterate:
            # ADMM checks up to the next polishing point, then one polishing attempt (a round,
            # not a lax.cond per check: under vmap a cond runs both branches on every check).
            # With polish_warm a start with multipliers (a warm start: its active set guessed)
            # makes its first attempt after polish_warm iterations (the first round is the
            # only one before any attempt; 0: a round of no checks)
            until = jnp.where(c.it < s.polish_start, s.polish_start, c.it + s.polish_every)
            if s.polish_warm is not None:
                first = (c.attempts == 0) & _has_multipliers(c.warm)
                until = jnp.where(first, min(s.polish_warm, s.polish_start), until)
            c = lax.while_loop(lambda d: (d.status < 0) & (d.it < until), outer, c)
            return attempt(c)
    else:
        round_ = outer

    def violation(out: _Iterate):
        zt = out.x[:-1] @ rows.Cx.T + out.u @ rows.Cu.T
        ztN = rows.CN @ out.x[-1] - tgtN
        return jnp.maximum(
            _inf(jnp.maximum(jnp.maximum(rows.lo - zt, zt - rows.hi), 0.0)),
            _inf(jnp.maximum(jnp.maximum(rows.loN - ztN, ztN - rows.hiN), 0.0) * rows.relN))

    return rows, outer, round_, violation


def _start(f, s: Settings, x0, N: int, m: int, warm: WarmStart) -> _Iterate:
    """The iterate a path solve starts from: ``warm``'s ``(z, y, rung)``, running."""
    dtype = x0.dtype
    return _Iterate(warm, jnp.zeros((N + 1, x0.shape[0]), dtype), jnp.zeros((N, m), dtype),
                    jnp.zeros((), jnp.int32), -jnp.ones((), jnp.int32),
                    jnp.asarray(jnp.inf, dtype), jnp.asarray(jnp.inf, dtype),
                    anderson.empty(max(s.anderson, 1), _pack(f, warm).shape[0], dtype),
                    jnp.zeros((2,), dtype), jnp.zeros((), bool), jnp.zeros((), jnp.int32))


def _path_solve(f, rows, W, D, dt, s: Settings, r, x0, tgtN, warm: WarmStart, bounds,
                axis_name=None, *, resume: _Iterate | None = None, rounds: int | None = None):
    """ADMM for one reference ``r (N+1, p)`` and its bounds ``(lo (N, c), hi, loN (c_N,),
    hiN)``; returns ``(_Iterate, violation)``. With ``axis_name`` (one axis of a decoupled
    path, vmapped under that name) the stopping test is the path's: its scales the largest
    over the path's axes (:func:`_peers`).

    ``resume``: an ``_Iterate`` of an earlier call to go on from (``warm`` is then unused; a
    stopped one does not move); ``rounds``: stop after at most this many rounds (with
    polishing: ADMM checks up to the next polishing point and one attempt; without: one
    check), running or not (``status`` -1). Resumed in pieces, a path runs the operations of
    one uninterrupted solve in the same order (:mod:`lqtjax.constrained.lanes`). Neither with
    ``Settings.unrolled``."""
    rows, outer, round_, violation = _parts(f, rows, W, D, dt, s, r, x0, tgtN, bounds,
                                            axis_name)
    N, m = r.shape[0] - 1, rows.Cu.shape[1]
    init = _start(f, s, x0, N, m, warm) if resume is None else resume
    if s.unrolled:
        if resume is not None or rounds is not None:
            raise ValueError("resume and rounds need the while_loop solve (settings.unrolled "
                             "must be False)")

        def body(c, _):
            new = outer(c)
            return jax.tree.map(lambda a, b: jnp.where(c.status < 0, b, a), c, new), None

        out, _ = lax.scan(body, init, None, length=-(-s.max_iter // s.check_every))
    elif rounds is None:
        out = lax.while_loop(lambda c: c.status < 0, round_, init)
    else:
        def counted(k_c):
            return k_c[0] + 1, round_(k_c[1])

        out = lax.while_loop(lambda k_c: (k_c[1].status < 0) & (k_c[0] < rounds), counted,
                             (jnp.zeros((), jnp.int32), init))[1]
    return out, violation(out)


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
                         s.polish_passes, _corrections(c.x.dtype))
    share = None if axis_name is None else partial(_peers, c, axis_name)
    prim, dual, st, _, sc = _check(f, rows, W, D, dt, s, r, cand.warm, cand.warm, cand.x,
                                   cand.u, cand.zt, cand.ztN, share)
    ok = (c.status < 0) & (st == SOLVED)
    c = c._replace(attempts=c.attempts + (c.status < 0).astype(jnp.int32))
    new = c._replace(warm=cand.warm, x=cand.x, u=cand.u, status=jnp.asarray(SOLVED, jnp.int32),
                     prim=prim, dual=dual, scales=sc, polished=jnp.ones((), bool))
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, c)


def _has_multipliers(w: WarmStart) -> Array:
    """``()`` bool: some multiplier of ``w`` is nonzero (a warm start; a cold one has none)."""
    return jnp.any(w.y != 0) | jnp.any(w.yN != 0)


def _peers(c: _Iterate, axis_name, scale_p, scale_d):
    """The path's scales: the largest over the axes named ``axis_name``, each axis that has
    stopped at its scales of its last check (a finished lane of a batched loop still runs)."""
    own = jnp.where(c.status < 0, jnp.stack([scale_p, scale_d]), c.scales)
    top = lax.pmax(jnp.where(jnp.isfinite(own), own, 0.0), axis_name)
    return top[0], top[1]
