"""Solution polishing (OSQP's, Stellato et al. 2020, §5.2) of the ADMM iterate of one path.

From the ADMM's multipliers the active set is guessed (``y > 0``: the row at its upper bound,
``y < 0``: at its lower bound, ``y = 0``: inactive), and the equality-constrained LQ problem on
that set is solved: the cost with the active rows held at their bounds. It is a time-varying
LQ problem per path (its active rows differ per step): the active rows enter as a penalty
``σ_i/2 (a_i' w - b_i)² + λ_i (a_i' w - b_i)`` per step, so the stage weights are
``Q_k = dt D'QD + Cx' diag(s_k) Cx``, ``N_k = Cx' diag(s_k) Cu``, ``R_k = dt P + Cu' diag(s_k)
Cu`` (``s_k`` the active rows' ``σ``, zero elsewhere), one Riccati pass per path
(:func:`_factor_tv`). The penalty's bias is removed as OSQP's iterative refinement does, here by
the method of multipliers on the same factorisation (``λ <- λ + σ (a' w - b)``, a few LQ
solves; ``σ_i = Settings.polish_sigma / (a_i' H^-1 a_i)`` so each step shrinks the bias by about
``polish_sigma``). Between refinements the active set is corrected once or more
(``Settings.polish_passes``; a primal-dual active-set step: rows whose multiplier has the wrong
sign leave, rows that the solution violates join) and refactorised.

The candidate is accepted only by the ADMM's own stopping rule (:func:`lqtjax.constrained.admm.
_check`): its multipliers are projected onto their sign (``max(λ, 0)`` at an upper bound,
``min(λ, 0)`` at a lower one, ``0`` off the set), ``z`` is the bound where the multiplier is
nonzero and ``clip(C w)`` elsewhere, and the path stops ``SOLVED`` with the polished solution
when the primal residual ``|C w - z|`` and the dual residual (the reduced gradient of the
Lagrangian with those multipliers) meet the tolerances. A wrong guess (a row that the solution
violates, a multiplier of the wrong sign that matters) fails that test and the ADMM continues,
unchanged. ``(z, y)`` of an accepted candidate are a valid ADMM point (``y`` in the normal cone
of the box at ``z``): warm starts from it work as from any ADMM iterate.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array, lax

from lqtjax.constrained.factor import _Factor, _lq, _riccati_step
from lqtjax.constrained.problem import WarmStart


class Candidate(NamedTuple):
    """A polished point of one path: the ADMM variables ``warm`` (``z``, ``y`` as the ADMM's,
    its rung kept), ``x (N+1, n)``, ``u (N, m)``, ``zt (N, c) = Cx x + Cu u`` and ``ztN (c_N,)
    = CN x_N - target``."""

    warm: WarmStart
    x: Array
    u: Array
    zt: Array
    ztN: Array


def _factor_tv(f: _Factor, W, D, rows, dt, s: Array, sN: Array):
    """Riccati pass of the LQ problem with the stage rows weighted ``s (N, c)`` and the final
    rows ``sN (c_N,)`` (per step, this path): returns gains ``K (N, 1, m, n)`` and ``Hinv (N, 1,
    m, m)`` in the layout of :class:`_Factor` (a ladder of one rung)."""
    Q0, R0 = dt * D.T @ W.Q @ D, dt * W.P
    PN = D.T @ W.S @ D + rows.CN.T @ (sN[:, None] * rows.CN)
    Ad, Bd = f.Ad, f.Bd

    def step(Pk1, s_k):
        Qx = Q0 + rows.Cx.T @ (s_k[:, None] * rows.Cx)
        Ru = R0 + rows.Cu.T @ (s_k[:, None] * rows.Cu)
        Nxu = rows.Cx.T @ (s_k[:, None] * rows.Cu)
        return _riccati_step(Ad, Bd, Qx, Ru, Nxu, Pk1)

    K, Hinv = lax.scan(step, PN, s, reverse=True)[1]
    return K[:, None], Hinv[:, None]


def _refine(f, rows, ref, K, Hinv, act, bnd, lam, sig, sigN, refine: int):
    """The method of multipliers on one factorisation: ``refine + 1`` LQ solves, each followed
    by ``λ <- λ + σ (a' w - b)`` on the active rows. ``act = (stage (N, c), final (c_N,))``
    bool, ``bnd`` their bound values, ``lam`` the multipliers; returns ``(x, u, zt, ztN, lam)``."""
    qx_ref, qN_ref, x0, tgtN = ref
    g = f._replace(K=K, Hinv=Hinv)
    (a, aN), (b, bN) = act, bnd
    s, sN = jnp.where(a, sig, 0.0), jnp.where(aN, sigN, 0.0)

    def solve(carry, _):
        lm, lmN = carry
        v, vN = jnp.where(a, lm - s * b, 0.0), jnp.where(aN, lmN - sN * bN, 0.0)
        x, u = _lq(g, x0, qx_ref + v @ rows.Cx, v @ rows.Cu,
                   qN_ref + rows.CN.T @ (vN - sN * tgtN), 0)
        zt = x[:-1] @ rows.Cx.T + u @ rows.Cu.T
        ztN = rows.CN @ x[-1] - tgtN
        lm = jnp.where(a, lm + s * (zt - b), 0.0)
        lmN = jnp.where(aN, lmN + sN * (ztN - bN), 0.0)
        return (lm, lmN), (x, u, zt, ztN)

    lam, outs = lax.scan(solve, lam, None, length=refine + 1)
    x, u, zt, ztN = (o[-1] for o in outs)
    return x, u, zt, ztN, lam


def _correct(f, rows, W, D, dt, ref, K, Hinv, act, sig, sigN, out):
    """One step of iterative refinement of :func:`_refine`'s last solve ``out = (x, u, zt, ztN,
    (λ, λN))``: the gradient of its penalised problem at ``(x, u)`` (the stage and final
    partials, the penalty's multiplier ``λ`` that the last update returned) in the working
    precision, and the LQ step ``-H⁻¹ g`` on the same factorisation (``x0 = 0``) that cancels
    it. In exact arithmetic the step is zero; in float32 the Riccati solves of a long horizon
    leave a gradient error that the stopping rule sees (issue 19: N = 2000, 1.4-17x the dual
    tolerance, while the float64 optimum rounded to float32 meets it with a 20x margin), and
    one step removes it. Returns ``out`` corrected, ``λ`` moved with the rows."""
    qx_ref, qN_ref, x0, tgtN = ref
    x, u, zt, ztN, (lam, lamN) = out
    (a, aN), s, sN = act, jnp.where(act[0], sig, 0.0), jnp.where(act[1], sigN, 0.0)
    gx = dt * x[:-1] @ (D.T @ W.Q @ D).T + qx_ref + lam @ rows.Cx
    gu = dt * u @ W.P.T + lam @ rows.Cu
    gN = (D.T @ W.S @ D) @ x[-1] + qN_ref + rows.CN.T @ lamN
    dx, du = _lq(f._replace(K=K, Hinv=Hinv), jnp.zeros_like(x0), gx, gu, gN, 0)
    x, u = x + dx, u + du
    zt2, ztN2 = x[:-1] @ rows.Cx.T + u @ rows.Cu.T, rows.CN @ x[-1] - tgtN
    lam = jnp.where(a, lam + s * (zt2 - zt), 0.0)
    lamN = jnp.where(aN, lamN + sN * (ztN2 - ztN), 0.0)
    return x, u, zt2, ztN2, (lam, lamN)


def _guess(y, lo, hi):
    """Active set and bound values from multipliers ``y``: upper where ``y > 0``, lower where
    ``y < 0`` (an open side is never active)."""
    up, dn = (y > 0) & jnp.isfinite(hi), (y < 0) & jnp.isfinite(lo)
    return up, dn, jnp.where(up, hi, jnp.where(dn, lo, 0.0))


def _update(lam, zt, up, dn, lo, hi):
    """One primal-dual active-set step: rows whose multiplier has the wrong sign leave, rows
    that the point violates join (at the bound they cross)."""
    up2 = (up & (lam >= 0)) | (~up & ~dn & (zt > hi))
    dn2 = (dn & (lam <= 0)) | (~up & ~dn & (zt < lo))
    y = jnp.where(up2, jnp.maximum(lam, jnp.finfo(lam.dtype).tiny),
                  jnp.where(dn2, jnp.minimum(lam, -jnp.finfo(lam.dtype).tiny), 0.0))
    return y


def polish(f: _Factor, rows, W, D, dt, ref, warm: WarmStart, unit: Array, unitN: Array,
           sigma: float, refine: int, passes: int, correct: int = 0) -> Candidate:
    """A polished candidate of one path from its ADMM point ``warm``.

    Args:
        f: the shared factor (for ``Ad``, ``Bd``); ``rows`` the path's rows and bounds
            (``lo, hi (N, c)``, ``loN, hiN (c_N,)``); ``W``, ``D``, ``dt`` the cost.
        ref: ``(qx_ref (N, n), qN_ref (n,), x0 (n,), tgtN (c_N,))``, the path's linear terms.
        warm: the ADMM's ``z, y (N, c)``, ``zN, yN (c_N,)``.
        unit, unitN: ``(c,)``, ``(c_N,)`` ``1 / (a_i' H^-1 a_i)``, the rows' curvature units.
        sigma: the penalty relative to those units; ``refine`` multiplier updates per
        factorisation; ``passes`` factorisations (active-set corrections between them);
        ``correct`` steps of iterative refinement of each factorisation's last solve
        (:func:`_correct`).

    Returns:
        a :class:`Candidate` (to be verified by the stopping rule).
    """
    sig, sigN = sigma * unit, sigma * unitN

    def solve(y, yN):
        up, dn, b = _guess(y, rows.lo, rows.hi)
        upN, dnN, bN = _guess(yN, rows.loN, rows.hiN)
        a, aN = up | dn, upN | dnN
        K, Hinv = _factor_tv(f, W, D, rows, dt, jnp.where(a, sig, 0.0),
                             jnp.where(aN, sigN, 0.0))
        out = _refine(f, rows, ref, K, Hinv, (a, aN), (b, bN),
                      (jnp.where(a, y, 0.0), jnp.where(aN, yN, 0.0)), sig, sigN, refine)
        for _ in range(correct):
            out = _correct(f, rows, W, D, dt, ref, K, Hinv, (a, aN), sig, sigN, out)
        x, u, zt, ztN, (lam, lamN) = out
        y2 = _update(lam, zt, up, dn, rows.lo, rows.hi)
        yN2 = _update(lamN, ztN, upN, dnN, rows.loN, rows.hiN)
        same = jnp.all(jnp.sign(y2) == jnp.sign(y)) & jnp.all(jnp.sign(yN2) == jnp.sign(yN))
        return (y2, yN2), (x, u, zt, ztN, lam, lamN, y, yN), same

    def body(c):
        (y, yN), _, _, p = c
        nxt, out, same = solve(y, yN)
        return nxt, out, same, p + 1

    # passes until the active set repeats (a fixed point of the active-set step) or
    # ``passes`` factorisations; the last solve's active set is the one returned
    first = solve(warm.y, warm.yN)
    _, (x, u, zt, ztN, lam, lamN, y, yN), _, _ = lax.while_loop(
        lambda c: ~c[2] & (c[3] < passes), body, (*first, jnp.ones((), jnp.int32)))
    up, dn, b = _guess(y, rows.lo, rows.hi)
    upN, dnN, bN = _guess(yN, rows.loN, rows.hiN)
    # the multipliers projected onto their signs; z at the bound where one is nonzero
    yp = jnp.where(up, jnp.maximum(lam, 0.0), jnp.where(dn, jnp.minimum(lam, 0.0), 0.0))
    ypN = jnp.where(upN, jnp.maximum(lamN, 0.0), jnp.where(dnN, jnp.minimum(lamN, 0.0), 0.0))
    z = jnp.where(yp != 0, b, jnp.clip(zt, rows.lo, rows.hi))
    zN = jnp.where(ypN != 0, bN, jnp.clip(ztN, rows.loN, rows.hiN))
    return Candidate(WarmStart(z, yp, zN, ypN, warm.rung), x, u, zt, ztN)
