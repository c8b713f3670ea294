"""The ADMM solve of the constrained LQT: scaled rows, one shared Riccati factorisation, the
OSQP iteration per path, batched (see the package docstring)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.constrained import axes
from lqtjax.constrained.factor import _factor, _Rows, _rows, row_curvatures

# CAPPED_REFINE and _check lived here before the loop moved to iteration.py: kept importable
from lqtjax.constrained.iteration import CAPPED_REFINE, _check, _Iterate, _path_solve  # noqa: F401
from lqtjax.constrained.problem import (
    DEFAULT_SETTINGS,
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
