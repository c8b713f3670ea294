"""The ADMM solve of the constrained LQT: scaled rows, one shared Riccati factorisation, the
OSQP iteration per path, batched (see the package docstring)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import ArrayLike

from lqtjax.constrained.problem import (
    DEFAULT_SETTINGS,
    FEASIBLE_VIOLATION,
    MAX_ITER,
    NON_FINITE,
    PRIMAL_INFEASIBLE,
    SOLVED,
    ConstrainedSolution,
    Limits,
    Settings,
    Terminal,
    WarmStart,
)
from lqtjax.core.discretize import zoh
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights, as_matrices


class _Rows(NamedTuple):
    """Constraint rows scaled by their bounds: stage ``z_k = Cx x_k + Cu u_k`` and final
    ``zN = CN x_N - target`` (limits rows with ``Cu = 0``, then terminal rows).

    Outside a path solve the bounds ``lo, hi`` are ``(B, N, c)`` and ``loN, hiN`` ``(B, c_N)``
    (per path and step, :class:`_Prepared`); inside it (:func:`_path_solve`) one path's
    ``(N, c)`` and ``(c_N,)``."""

    Cx: Array
    Cu: Array
    lo: Array
    hi: Array
    CN: Array
    loN: Array
    hiN: Array
    sN: Array  # (c_N,) scales of the final rows (to scale a per-path target)
    relN: Array  # (c_N,) factor from a final row's scaled units to units of its bound
    termN: Array  # (c_N,) 1.0 on terminal rows, 0.0 on limit rows


class _Factor(NamedTuple):
    """The shared Riccati factorisation of the ADMM w-step (module docstring)."""

    Ad: Array
    Bd: Array
    K: Array  # (N, m, n) u_k = K_k x_k + k_k
    Hinv: Array  # (N, m, m) (Ru + Bd' P_{k+1} Bd)^-1
    Acl: Array  # (N, n, n) Ad + Bd K_k


def _scales(lo, hi):
    """``(c,)`` row scales: the largest finite ``|bound|`` of each row over any leading axes."""
    lo, hi = jnp.asarray(lo), jnp.asarray(hi)
    big = jnp.maximum(jnp.where(jnp.isfinite(lo), jnp.abs(lo), 0.0),
                      jnp.where(jnp.isfinite(hi), jnp.abs(hi), 0.0))
    big = jnp.max(big.reshape(-1, big.shape[-1]), axis=0)
    return jnp.where(big > 0, big, 1.0)


def _stage_final(bound, N: int, batch: tuple, state_rows):
    """A bound ``(c,)`` / ``(..., K, c)`` as ``(B, N, c)`` stage and ``(B, c_state)`` final."""
    c = bound.shape[-1]
    stage = bound if bound.ndim == 1 else bound[..., :N, :]
    final = bound[..., state_rows] if bound.ndim == 1 else bound[..., -1, state_rows]
    B = int(np.prod(batch, dtype=int))
    return (jnp.broadcast_to(stage, (*batch, N, c)).reshape(B, N, c),
            jnp.broadcast_to(final, (*batch, len(state_rows))).reshape(B, len(state_rows)))


def _rows(limits: Limits, terminal: Terminal | None, n: int, dtype, N: int = 1,
          batch: tuple = ()) -> _Rows:
    lower, upper = jnp.asarray(limits.lower), jnp.asarray(limits.upper)
    s = _scales(lower, upper)
    Cx, Cu = limits.Cx / s[:, None], limits.Cu / s[:, None]
    state_rows = np.flatnonzero(~np.any(np.asarray(limits.Cu) != 0, axis=1))
    lo, loN = _stage_final(lower / s, N, batch, state_rows)
    hi, hiN = _stage_final(upper / s, N, batch, state_rows)
    CN = Cx[state_rows]
    sN, relN = jnp.ones(len(state_rows)), jnp.ones(len(state_rows))
    termN = jnp.zeros(len(state_rows))
    if terminal is not None:
        # terminal rows (tight tolerances) scaled to the mean norm of the stage rows, not by
        # their bounds: ADMM converges badly on rows a thousand times longer than the others
        mean = jnp.sqrt(jnp.mean(jnp.sum(Cx**2, 1) + jnp.sum(Cu**2, 1)))
        a = jnp.linalg.norm(terminal.C, axis=1) / mean
        a = jnp.where(a > 0, a, 1.0)
        CN = jnp.concatenate([CN, terminal.C / a[:, None]])
        tile = lambda b: jnp.broadcast_to(b / a, (loN.shape[0], a.shape[0]))  # noqa: E731
        loN = jnp.concatenate([loN, tile(terminal.lower)], axis=1)
        hiN = jnp.concatenate([hiN, tile(terminal.upper)], axis=1)
        sN = jnp.concatenate([sN, a])
        relN = jnp.concatenate([relN, a / _scales(terminal.lower, terminal.upper)])
        termN = jnp.concatenate([termN, jnp.ones(a.shape)])
    cast = lambda a: jnp.asarray(a, dtype).reshape(a.shape)  # noqa: E731
    return _Rows(*(cast(a) for a in (Cx, Cu, lo, hi, CN.reshape(-1, n), loN, hiN, sN, relN,
                                     termN)))


def row_curvatures(system: LinearSystem, W: Weights, rows: _Rows, dt, N: int):
    """``a_i' H^-1 a_i`` for each (scaled) constraint row ``a_i`` in the reduced space of u,
    ``H`` the Hessian of the cost alone: the stage rows at ``k = N // 2``, the final rows at N.

    Each is the response of the row to a unit impulse on itself, one LQ solve on the factor of
    the cost alone (``ρ = 0``); ``ρ_i = Settings.rho / (a_i' H^-1 a_i)`` balances the rows
    (OSQP's aim ``ρ A H^-1 A' ≈ I`` on its diagonal). Returns ``((c,), (c_N,))``.
    """
    c, cN = rows.Cx.shape[0], rows.CN.shape[0]
    n, m = rows.Cx.shape[1], rows.Cu.shape[1]
    f0 = _factor(system, W, rows, jnp.zeros((c,), rows.Cx.dtype),
                 jnp.zeros((cN,), rows.Cx.dtype), dt, N)
    k, x0 = N // 2, jnp.zeros((n,), rows.Cx.dtype)

    def stage(ax, au):
        x, u = _lq(f0, x0, jnp.zeros((N, n), ax.dtype).at[k].set(ax),
                   jnp.zeros((N, m), ax.dtype).at[k].set(au), jnp.zeros((n,), ax.dtype))
        return -(ax @ x[k] + au @ u[k])

    def final(aN):
        x, _ = _lq(f0, x0, jnp.zeros((N, n), aN.dtype), jnp.zeros((N, m), aN.dtype), aN)
        return -aN @ x[-1]

    return jax.vmap(stage)(rows.Cx, rows.Cu), jax.vmap(final)(rows.CN)


def _factor(system: LinearSystem, W: Weights, rows: _Rows, rho, rhoN, dt, N: int) -> _Factor:
    """Riccati pass of the w-step: reverse ``lax.scan`` over N steps, time-invariant data."""
    A, B, D = system
    Ad, Bd = zoh(A, B, dt)
    Qx = dt * D.T @ W.Q @ D + rows.Cx.T @ (rho[:, None] * rows.Cx)
    Ru = dt * W.P + rows.Cu.T @ (rho[:, None] * rows.Cu)
    Nxu = rows.Cx.T @ (rho[:, None] * rows.Cu)
    PN = D.T @ W.S @ D + rows.CN.T @ (rhoN[:, None] * rows.CN)

    def step(Pk1, _):
        BP = Bd.T @ Pk1
        H = Ru + BP @ Bd
        Hux = Nxu.T + BP @ Ad
        Hinv = jnp.linalg.inv(0.5 * (H + H.T))
        K = -Hinv @ Hux
        Pk = Qx + Ad.T @ Pk1 @ Ad + Hux.T @ K
        return 0.5 * (Pk + Pk.T), (K, Hinv, Ad + Bd @ K)

    _, (K, Hinv, Acl) = lax.scan(step, PN, None, length=N, reverse=True)
    return _Factor(Ad, Bd, K, Hinv, Acl)


def _lq(f: _Factor, x0, qx, qu, qN):
    """Linear part of the w-step: reverse pass for the feedforward, forward pass for x, u.

    ``qx (N, n)``, ``qu (N, m)``, ``qN (n,)`` linear cost terms; returns ``x (N+1, n)``,
    ``u (N, m)``.
    """

    def back(p, xs):
        K, Hinv, Acl, qx_k, qu_k = xs
        hu = qu_k + f.Bd.T @ p
        return qx_k + K.T @ qu_k + Acl.T @ p, -Hinv @ hu

    _, kff = lax.scan(back, qN, (f.K, f.Hinv, f.Acl, qx, qu), reverse=True)

    def fwd(x, xs):
        K, k = xs
        u = K @ x + k
        return f.Ad @ x + f.Bd @ u, (x, u)

    xN, (x, u) = lax.scan(fwd, x0, (f.K, kff))
    return jnp.concatenate([x, xN[None]]), u


def _costates(f: _Factor, a, b, aN):
    """Reduced gradients ``g_k = b_k + Bd' λ_{k+1}``, ``λ_k = a_k + Ad' λ_{k+1}``, ``λ_N = aN``
    (columns stacked: several gradients in one reverse scan). ``a (N, n, j)``, ``b (N, m, j)``."""

    def back(lam, xs):
        a_k, b_k = xs
        return a_k + f.Ad.T @ lam, b_k + f.Bd.T @ lam

    _, g = lax.scan(back, aN, (a, b), reverse=True)
    return g


class _Iterate(NamedTuple):
    warm: WarmStart  # unbatched inside the path solve
    x: Array
    u: Array
    it: Array
    status: Array  # -1 while running
    prim: Array
    dual: Array


def _admm_step(f, rows, rho, rhoN, alpha, ref, warm):
    """One OSQP iteration: the w-step (an LQ solve on the shared factor), then z and y."""
    qx_ref, qN_ref, x0, tgtN = ref
    v, vN = warm.z - warm.y / rho, warm.zN - warm.yN / rhoN
    qx = qx_ref - (rho * v) @ rows.Cx
    qu = -(rho * v) @ rows.Cu
    qN = qN_ref - rows.CN.T @ (rhoN * (vN + tgtN))
    x, u = _lq(f, x0, qx, qu, qN)
    zt = x[:-1] @ rows.Cx.T + u @ rows.Cu.T
    ztN = rows.CN @ x[-1] - tgtN
    zr, zrN = alpha * zt + (1 - alpha) * warm.z, alpha * ztN + (1 - alpha) * warm.zN
    z = jnp.clip(zr + warm.y / rho, rows.lo, rows.hi)
    zN = jnp.clip(zrN + warm.yN / rhoN, rows.loN, rows.hiN)
    new = WarmStart(z, warm.y + rho * (zr - z), zN, warm.yN + rhoN * (zrN - zN))
    return new, x, u, zt, ztN


def _inf(a):
    return jnp.max(jnp.abs(a), initial=0.0)


def _support(d, lo, hi):
    return jnp.sum(jnp.where(d > 0, hi * d, 0.0) + jnp.where(d < 0, lo * d, 0.0))


def _check(f, rows, W, D, dt, rho, s: Settings, r, old, new, x, u, zt, ztN):
    """OSQP residuals and the primal infeasibility certificate after one step ``old -> new``.

    Returns ``(prim, dual, status)`` with status -1 (continue), SOLVED, PRIMAL_INFEASIBLE or
    NON_FINITE. The dual residual is the reduced gradient of the Lagrangian in u (one reverse
    scan of the costate, three columns: cost, multipliers, multiplier step).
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
    eps_p = s.eps_abs + s.eps_rel * jnp.maximum(jnp.maximum(_inf(zt), _inf(ztN)),
                                                jnp.maximum(_inf(new.z), _inf(new.zN)))
    # OSQP's eps_abs + eps_rel max(|Px|, |q|, |A'y|) in the reduced space, both parts relative
    # (an absolute part would need a unit of the cost gradient)
    Pu = dt * u @ W.P.T
    eps_d = (s.eps_abs + s.eps_rel) * jnp.maximum(jnp.maximum(_inf(Pu), _inf(gf - Pu)), _inf(gy))
    # certificate: A_u' dy ~ 0 and (hi - c0)' dy+ + (lo - c0)' dy- < 0, c0 = z(u = 0)
    nd = jnp.maximum(_inf(dy), _inf(dyN))
    c0dy = jnp.sum(dy * zt) + jnp.sum(dyN * ztN) - jnp.sum(gd * u)
    supp = _support(dy, rows.lo, rows.hi) + _support(dyN, rows.loN, rows.hiN) - c0dy
    infeasible = (nd > 0) & (_inf(gd) <= s.eps_pinf * nd) & (supp < -s.eps_pinf * nd)
    finite = jnp.all(jnp.isfinite(x)) & jnp.isfinite(prim) & jnp.isfinite(dual)
    status = jnp.where(~finite, NON_FINITE, jnp.where(
        (prim <= eps_p) & (dual <= eps_d), SOLVED, jnp.where(infeasible, PRIMAL_INFEASIBLE, -1)))
    return prim, dual, status.astype(jnp.int32)


def _path_solve(f, rows, W, D, dt, rho, rhoN, s: Settings, r, x0, tgtN, warm: WarmStart,
                bounds):
    """ADMM for one reference ``r (N+1, p)`` and its bounds ``(lo (N, c), hi, loN (c_N,),
    hiN)``; returns ``(_Iterate, violation)``."""
    rows = rows._replace(lo=bounds[0], hi=bounds[1], loN=bounds[2], hiN=bounds[3])
    ref = (-dt * r[:-1] @ (D.T @ W.Q).T, -D.T @ W.S @ r[-1], x0, tgtN)

    def outer(c: _Iterate) -> _Iterate:
        w = lax.fori_loop(0, s.check_every - 1,
                          lambda _, w: _admm_step(f, rows, rho, rhoN, s.alpha, ref, w)[0], c.warm)
        new, x, u, zt, ztN = _admm_step(f, rows, rho, rhoN, s.alpha, ref, w)
        prim, dual, st = _check(f, rows, W, D, dt, rho, s, r, w, new, x, u, zt, ztN)
        it = c.it + s.check_every
        st = jnp.where((st < 0) & (it >= s.max_iter), MAX_ITER, st).astype(jnp.int32)
        return _Iterate(new, x, u, it, st, prim, dual)

    N, n, m = r.shape[0] - 1, x0.shape[0], rows.Cu.shape[1]
    dtype = x0.dtype
    init = _Iterate(warm, jnp.zeros((N + 1, n), dtype), jnp.zeros((N, m), dtype),
                    jnp.zeros((), jnp.int32), -jnp.ones((), jnp.int32),
                    jnp.asarray(jnp.inf, dtype), jnp.asarray(jnp.inf, dtype))
    if s.unrolled:
        def body(c, _):
            new = outer(c)
            return jax.tree.map(lambda a, b: jnp.where(c.status < 0, b, a), c, new), None

        out, _ = lax.scan(body, init, None, length=-(-s.max_iter // s.check_every))
    else:
        out = lax.while_loop(lambda c: c.status < 0, outer, init)
    zt = out.x[:-1] @ rows.Cx.T + out.u @ rows.Cu.T
    ztN = rows.CN @ out.x[-1] - tgtN
    viol = jnp.maximum(
        _inf(jnp.maximum(jnp.maximum(rows.lo - zt, zt - rows.hi), 0.0)),
        _inf(jnp.maximum(jnp.maximum(rows.loN - ztN, ztN - rows.hiN), 0.0) * rows.relN))
    return out, viol


def _solution(out: _Iterate, viol, D, batch, scale) -> ConstrainedSolution:
    u = jnp.concatenate([out.u, out.u[:, -1:]], axis=1)
    sh = lambda a: a.reshape(batch + a.shape[1:])  # noqa: E731
    feasible = (out.status == SOLVED) & (viol <= FEASIBLE_VIOLATION)
    return ConstrainedSolution(
        x=sh(out.x), u=sh(u), y=sh(out.x @ D.T), iterations=sh(out.it),
        primal_residual=sh(out.prim), dual_residual=sh(out.dual), violation=sh(viol),
        feasible=sh(feasible), status=sh(out.status),
        warm=jax.tree.map(sh, out.warm), scale=sh(jnp.broadcast_to(scale, out.it.shape)))


def _cold(rows: _Rows, B: int, N: int, dtype) -> WarmStart:
    c, cN = rows.Cx.shape[0], rows.CN.shape[0]
    z = jnp.zeros((B, N, c), dtype)
    return WarmStart(z, z, jnp.zeros((B, cN), dtype), jnp.zeros((B, cN), dtype))


def _bounds(rows: _Rows):
    return rows.lo, rows.hi, rows.loN, rows.hiN


def _one_dt(system, W, rows, dt, settings, r, x0, tgtN, warm, bounds):
    rho, rhoN = _rhos(system, W, rows, dt, settings, r.shape[0] - 1)
    f = _factor(system, W, rows, rho, rhoN, dt, r.shape[0] - 1)
    return _path_solve(f, rows, W, system.D, dt, rho, rhoN, settings, r, x0, tgtN, warm,
                       bounds)


def _rhos(system, W, rows, dt, settings, N):
    """Per-row ADMM steps ``(c,)``, ``(c_N,)`` from :func:`row_curvatures`."""
    kc, kN = row_curvatures(system, W, rows, dt, N)
    tiny = jnp.finfo(kc.dtype).tiny
    rhoN = settings.rho / jnp.maximum(kN, tiny)
    return settings.rho / jnp.maximum(kc, tiny), rhoN * jnp.where(rows.termN > 0,
                                                                  settings.rho_terminal, 1.0)


@jax.jit(static_argnames=("settings",))
def _core(system, W, rows, dt, r, x0, tgtN, warm, settings):
    rho, rhoN = _rhos(system, W, rows, dt, settings, r.shape[1] - 1)
    f = _factor(system, W, rows, rho, rhoN, dt, r.shape[1] - 1)  # shared by the batch
    run = lambda r, x0, t, w, b: _path_solve(f, rows, W, system.D, dt, rho,  # noqa: E731
                                             rhoN, settings, r, x0, t, w, b)
    return jax.vmap(run)(r, x0, tgtN, warm, _bounds(rows))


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
    _check_limits(limits, n, m, reference.shape[-2] - 1, batch)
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


def _check_limits(limits: Limits, n: int, m: int, N: int, batch: tuple) -> None:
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


def solve_constrained(system: LinearSystem, weights: Weights, reference: ArrayLike, dt: float,
                      limits: Limits, x0: ArrayLike | None = None, *,
                      terminal: Terminal | None = None, warm_start: WarmStart | None = None,
                      settings: Settings = DEFAULT_SETTINGS) -> ConstrainedSolution:
    """Discrete (ZOH) LQT under box limits, by ADMM on one shared Riccati factorisation.

    Args:
        system: ``LinearSystem`` ``A (n, n)``, ``B (n, m)``, ``D (p, n)``.
        weights: ``Weights(Q, P, S)`` as for :func:`lqtjax.solve` (the discrete cost ``J_d``).
        reference: ``(..., N+1, p)`` samples ``dt`` apart; leading axes are a batch.
        dt: sample period [s].
        limits: :class:`Limits` (see :func:`derivative_limits`).
        x0: ``(n,)`` or ``(..., n)`` initial states; default zeros.
        terminal: optional :class:`Terminal` rows at ``t_N`` (see :func:`arrival`).
        warm_start: ``sol.warm`` of a previous solve of the same shapes.
        settings: :class:`Settings`.

    Returns:
        :class:`ConstrainedSolution`, batch shape that of ``reference``.
    """
    if not isinstance(settings, Settings):
        raise TypeError(f"settings must be a constrained.Settings, got {type(settings).__name__}")
    pr = _prepare(system, weights, reference, dt, limits, x0, terminal)
    B, N = pr.r.shape[0], pr.r.shape[1] - 1
    warm = _cold(pr.rows, B, N, pr.dtype) if warm_start is None else _warm(warm_start, pr)
    with jax.default_matmul_precision("highest"):
        out, viol = _core(pr.system, pr.W, pr.rows, jnp.asarray(dt, pr.dtype), pr.r, pr.x0,
                          pr.tgtN, warm, settings)
    return _solution(out, viol, pr.system.D, pr.batch, jnp.ones((), pr.dtype))


def _warm(warm: WarmStart, pr: _Prepared) -> WarmStart:
    if not isinstance(warm, WarmStart):
        raise TypeError(f"warm_start must be a WarmStart (sol.warm), got {type(warm).__name__}")
    B, N = pr.r.shape[0], pr.r.shape[1] - 1
    c, cN = pr.rows.Cx.shape[0], pr.rows.CN.shape[0]
    want = ((B, N, c), (B, N, c), (B, cN), (B, cN))
    out = []
    for name, a, shape in zip(WarmStart._fields, warm, want, strict=True):
        a = jnp.asarray(a, pr.dtype)
        if a.size != int(np.prod(shape)):
            raise ValueError(f"warm_start.{name} must have {shape[1:]} per path for "
                             f"{B} paths, got shape {a.shape}")
        out.append(a.reshape(shape))
    return WarmStart(*out)
