"""The ADMM's linear algebra: the constraint rows scaled by their bounds, the Riccati
factorisations of the w-step for a ladder of ADMM steps ρ (shared by every path and
iteration), the LQ solve on one rung of that ladder, and the costate pass of the residuals."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax

from lqtjax.constrained.problem import Limits, Terminal
from lqtjax.core.discretize import zoh
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights

# The LQ passes of every ADMM iteration are latency-bound on a CPU (a few us of loop overhead
# per step of small matrix-vector products). Unrolling the two scans by 4 cut one solve
# (6 axes, triple integrator, N = 200, B = 1, 190 iterations) from 257 to 175 ms for 1.6 s more
# compile; 8 gave 206 ms, 16 490 ms (same iterates, bit for bit).
UNROLL = 4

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
    """Riccati factorisations of the w-step, one per rung of the ρ ladder (the quadratic part
    ``dt D'QD + Cx' ρ Cx``, ``dt P + Cu' ρ Cu``, cross term ``Cx' ρ Cu``, final ``D'SD +
    CN' ρN CN``): ``u_k = K_k x_k + k_k`` with ``K_k = -H_k^-1 (Bd' P_{k+1} Ad + N')``."""

    Ad: Array  # (n, n)
    Bd: Array  # (n, m)
    K: Array  # (N, L, m, n)
    Hinv: Array  # (N, L, m, m) (Ru + Bd' P_{k+1} Bd)^-1
    rho: Array  # (L, c) the stage rows' steps on each rung
    rhoN: Array  # (L, c_N) the final rows'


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
    f0 = _factor(system, W, rows, jnp.zeros((1, c), rows.Cx.dtype),
                 jnp.zeros((1, cN), rows.Cx.dtype), dt, N)
    k, x0 = N // 2, jnp.zeros((n,), rows.Cx.dtype)

    def stage(ax, au):
        x, u = _lq(f0, x0, jnp.zeros((N, n), ax.dtype).at[k].set(ax),
                   jnp.zeros((N, m), ax.dtype).at[k].set(au), jnp.zeros((n,), ax.dtype))
        return -(ax @ x[k] + au @ u[k])

    def final(aN):
        x, _ = _lq(f0, x0, jnp.zeros((N, n), aN.dtype), jnp.zeros((N, m), aN.dtype), aN)
        return -aN @ x[-1]

    return jax.vmap(stage)(rows.Cx, rows.Cu), jax.vmap(final)(rows.CN)


def _riccati_step(Ad, Bd, Qx, Ru, Nxu, Pk1):
    """One step of the w-step's Riccati pass with cross term ``Nxu (n, m)``: ``(P_k, (K_k
    (m, n), Hinv_k (m, m)))`` from ``P_{k+1} (n, n)`` (shared by :func:`_factor` and the
    per-path passes of :mod:`lqtjax.constrained.polish`)."""
    BP = Bd.T @ Pk1
    H = Ru + BP @ Bd
    Hux = Nxu.T + BP @ Ad
    Hinv = jnp.linalg.inv(0.5 * (H + H.T))
    K = -Hinv @ Hux
    Pk = Qx + Ad.T @ Pk1 @ Ad + Hux.T @ K
    return 0.5 * (Pk + Pk.T), (K, Hinv)


def _factor(system: LinearSystem, W: Weights, rows: _Rows, rho, rhoN, dt, N: int) -> _Factor:
    """Riccati passes of the w-step for the steps ``rho (L, c)``, ``rhoN (L, c_N)``: one reverse
    ``lax.scan`` over N steps (time-invariant data), vmapped over the L rungs."""
    A, B, D = system
    Ad, Bd = zoh(A, B, dt)

    def one(rho, rhoN):
        Qx = dt * D.T @ W.Q @ D + rows.Cx.T @ (rho[:, None] * rows.Cx)
        Ru = dt * W.P + rows.Cu.T @ (rho[:, None] * rows.Cu)
        Nxu = rows.Cx.T @ (rho[:, None] * rows.Cu)
        PN = D.T @ W.S @ D + rows.CN.T @ (rhoN[:, None] * rows.CN)

        def step(Pk1, _):
            return _riccati_step(Ad, Bd, Qx, Ru, Nxu, Pk1)

        return lax.scan(step, PN, None, length=N, reverse=True)[1]

    K, Hinv = jax.vmap(one)(rho, rhoN)  # (L, N, ...)
    return _Factor(Ad, Bd, jnp.moveaxis(K, 0, 1), jnp.moveaxis(Hinv, 0, 1), rho, rhoN)


def _lq(f: _Factor, x0, qx, qu, qN, j=0):
    """Linear part of the w-step on rung ``j`` of the ladder: reverse pass for the
    feedforward, forward pass for x, u.

    ``qx (N, n)``, ``qu (N, m)``, ``qN (n,)`` linear cost terms, ``j ()`` int; returns
    ``x (N+1, n)``, ``u (N, m)``. The rung is picked inside the scans' bodies (one ``(m, n)``
    gain a step), so a batch of paths on different rungs never copies a factorisation.
    """

    def back(p, xs):
        K, Hinv, qx_k, qu_k = xs
        hu = qu_k + f.Bd.T @ p
        # p_k = qx_k + K'qu_k + (Ad + Bd K)' p_{k+1} = qx_k + Ad' p_{k+1} + K' hu
        return qx_k + f.Ad.T @ p + K[j].T @ hu, -Hinv[j] @ hu

    _, kff = lax.scan(back, qN, (f.K, f.Hinv, qx, qu), reverse=True, unroll=UNROLL)

    def fwd(x, xs):
        K, k = xs
        u = K[j] @ x + k
        return f.Ad @ x + f.Bd @ u, (x, u)

    xN, (x, u) = lax.scan(fwd, x0, (f.K, kff), unroll=UNROLL)
    return jnp.concatenate([x, xN[None]]), u


def _costates(f: _Factor, a, b, aN):
    """Reduced gradients ``g_k = b_k + Bd' λ_{k+1}``, ``λ_k = a_k + Ad' λ_{k+1}``, ``λ_N = aN``
    (columns stacked: several gradients in one reverse scan). ``a (N, n, j)``, ``b (N, m, j)``."""

    def back(lam, xs):
        a_k, b_k = xs
        return a_k + f.Ad.T @ lam, b_k + f.Bd.T @ lam

    _, g = lax.scan(back, aN, (a, b), reverse=True)
    return g
