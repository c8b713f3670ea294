"""The per-reference half of a sequential solve in two sweeps over memory (issue 20, item 3).

:func:`lqtjax.core.solve.solve_core` with the ``"sequential"`` strategy runs the adjoint (17)
and the forward pass (19) as two ``lax.scan`` over time; here each also does what the other
stages did in passes of their own over the ``(N+1, ·, B)`` arrays:

- the **backward sweep** reads the references in the caller's layout ``(B, N+1, p)``, a chunk of
  ``T`` steps at a time, and forms ``h_k = [Phi_k', adj_r_k] [h_{k+1}; r_k; r_{k+1}]`` (one
  stacked product a step: (17) with its forcing); it writes ``h`` for the forward sweep
  batch-last by chunks ``(N/T, T, n, B)`` and, when asked, into the caller's layout
  ``(B, N+1, n)`` directly (a ``dynamic_update_slice`` of each chunk, no transpose of the whole
  array afterwards);
- the **forward sweep** reads the references and ``h`` the same way; one stacked product a step,
  the scheme's ``sweep_matrix``, gives ``x_{k+1}`` (19), the control (13) and (for the cost)
  ``λ_{k+1}`` from ``[x_k; h_{k+1}; r_k; r_{k+1}]``; the running cost is summed per chunk, then
  over chunks; the finiteness checks of ``Solution.status`` are reduced per chunk; ``x``, ``u``
  and ``y = D x`` (those asked for) are written into the caller's layout.

Against the stage-by-stage path (a pass over ``(N+1, ·, B)`` arrays per stage, six separate
products a forward step, the layout copies in and out) that is 1.9-2.6x less time with all
outputs and 3-5x with u only at B = 1024, N = 4000, 2 DOF, float32 on the 2-core CPU
(``experiments/bench_solve.py --sections sweeps``, experiments/README.md). What remains above
the memory floor is mostly the transposed writes of x, y and h (batch-last in the sweep,
batch-first for the caller: about 25 ms per written column of B (N+1) numbers there).

The stacked products are the stage-by-stage path's sums regrouped (``u = (F K) z`` where that
path has ``F (K z)``; the cost's sum runs in another order), so the two agree to rounding
(``tests/core/test_sweep.py``); the other strategies keep that path. ``T`` is the largest divisor
of N up to :func:`chunk_for`'s bound (1 for a prime N: still correct, only shorter writes).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax.core.adjoint import adjoint_pass
from lqtjax.core.forward import forward_pass
from lqtjax.core.linalg import mm, mv

# the most steps per chunk (T) when x, y or h is written in the caller's layout; 1 when only
# u (and the cost) are: B = 1024, N = 4000, 2 DOF, float32 on the 2-core CPU, all outputs
# 379 / 338 / 322 / 366 / 421 ms for T = 1 / 2 / 4 / 8 / 16, u only 133 / 147 / 181 / 208 /
# 223 ms (one process, interleaved; experiments/README.md, "two sweeps")
CHUNK = 4


def chunk_for(want) -> int:
    """The chunk bound for the outputs ``want``: :data:`CHUNK` if x, y or h is asked, else 1."""
    return CHUNK if set(want) & {"x", "y", "h"} else 1


def chunk_length(n_steps: int, most: int = CHUNK) -> int:
    """``T``: the largest divisor of ``n_steps`` that is ``<= most``."""
    return max(t for t in range(1, min(most, n_steps) + 1) if n_steps % t == 0)


def _lanes(r: Array, start, length: int) -> Array:
    """``r (B, N+1, p)`` samples ``start .. start+length-1`` batch-last: ``(length, p, B)``."""
    return jnp.moveaxis(jax.lax.dynamic_slice_in_dim(r, start, length, axis=1), 0, -1)


def _write(buf: Array | None, rows: Array, start) -> Array | None:
    """``rows (T, k, B)`` into ``buf (B, N+1, k)`` at samples ``start ..``; ``None`` stays."""
    if buf is None:
        return None
    return jax.lax.dynamic_update_slice_in_dim(buf, jnp.moveaxis(rows, -1, 0), start, axis=1)


def _finite(a: Array) -> Array:
    """``(T, k, B) -> (B,)``: every entry of each lane finite."""
    return jnp.all(jnp.isfinite(a), axis=(0, 1))


def sweep_matrices(scheme, model, gains, maps) -> tuple:
    """``(M_b, M, M_lam)``: the stacked per-step matrices of the two sweeps (``maps`` with
    ``K = N``): ``M_b = [Phi', adj_r] (N, n, n+2p)`` and the scheme's ``sweep_matrix``.
    Reference-independent: :func:`lqtjax.core.solve.prepare_core` computes them once."""
    M_b = jnp.concatenate([jnp.swapaxes(maps.Phi, -1, -2), maps.adj_r], axis=-1)
    return (M_b, *scheme.sweep_matrix(model, gains, maps))


def backward_sweep(M_b: Array, r: Array, h_final: Array, h_prev: Array | None, *,
                   public: bool, chunk: int | None = None):
    """The adjoint (17) backward, from the references in the caller's layout.

    Args:
        M_b: ``(N, n, n+2p)`` from :func:`sweep_matrices`.
        r: ``(B, N+1, p)`` references.
        h_final: ``(n, B)`` ``h_N``.
        h_prev: ``(n, B)`` ``h_{N-1}`` computed apart (finite horizon,
            :func:`lqtjax.core.adjoint.terminal_step`), or ``None``.
        public: also write ``h`` in the caller's layout.

    Returns:
        ``(h_0 (n, B), h_next (N/T, T, n, B), h (B, N+1, n) or None)``; ``h_next`` holds
        ``h_{k+1}`` at step ``k``, the forward sweep's input.
    """
    B, N = r.shape[0], r.shape[1] - 1
    n = h_final.shape[0]
    T = chunk_length(N, CHUNK if chunk is None else chunk)
    C = N // T
    xs = (jnp.arange(C), M_b.reshape((C, T, *M_b.shape[1:])))
    buf = jnp.zeros((B, N + 1, n), h_final.dtype) if public else None

    def step(h_next, xs):
        Mk, rr, last = xs
        h = mm(Mk, jnp.concatenate([h_next, rr], axis=0))  # Phi' h_{k+1} + adj_r [r_k; r_{k+1}]
        if h_prev is not None:
            h = jnp.where(last, h_prev, h)
        return h, h_next

    def body(carry, xs):
        h_next, buf = carry
        c, Mc = xs
        rc = _lanes(r, c * T, T + 1)
        rr = jnp.concatenate([rc[:-1], rc[1:]], axis=1)  # (T, 2p, B)
        last = c * T + jnp.arange(T) == N - 1
        h, hs = jax.lax.scan(step, h_next, (Mc, rr, last), reverse=True)
        return (h, _write(buf, hs, c * T + 1)), hs

    (h0, buf), hs = jax.lax.scan(body, (h_final, buf), xs, reverse=True)
    if buf is not None:
        buf = buf.at[:, 0].set(h0.T)
    return h0, hs, buf


def forward_sweep(scheme, core, mats, r: Array, x0: Array, h0: Array, hs: Array, want,
                  chunk: int | None = None):
    """The trajectory (19), the control, ``y``, the cost and the checks, in one sweep forward.

    Args:
        scheme: the scheme object (its ``sweep_*`` methods).
        core: ``lqtjax.core.solve.Core`` (model, gains).
        mats: :func:`sweep_matrices`.
        r: ``(B, N+1, p)`` references; ``x0 (n, B)``; ``h0 (n, B)`` and ``hs`` from
            :func:`backward_sweep`.
        want: the set of outputs asked for.

    Returns:
        dict with ``"x"``, ``"u"``, ``"y"`` ``(B, N+1, ·)`` (those asked for), ``"cost"``
        ``(B,)`` (if asked), ``"ok"`` ``(B,)`` (x, h and, when computed, u finite) and
        ``"r_ok"`` ``(B,)`` (the references finite).
    """
    B, N, p = r.shape[0], r.shape[1] - 1, r.shape[2]
    n, m = x0.shape[0], core.model.system.n_inputs
    D = core.model.system.D
    T = chunk_length(N, CHUNK if chunk is None else chunk)
    C = N // T
    want_u, want_cost = bool(want & {"u", "cost"}), "cost" in want
    const = scheme.sweep_const(core.model, core.gains)
    _, M, M_lam = mats
    if want_cost and M_lam is not None:  # the cost's λ_{k+1} rows below x_{k+1}, u
        M = jnp.concatenate([M, M_lam], axis=1)
    xs = (jnp.arange(C), hs, M.reshape((C, T, *M.shape[1:])))
    dtype = x0.dtype
    bufs = {name: jnp.zeros((B, N + 1, k), dtype)
            for name, k in (("x", n), ("u", m), ("y", p)) if name in want}
    state0, u0 = scheme.sweep_start(const, x0, h0)
    zero = jnp.zeros((B,), dtype)

    def step(carry, xs):
        x, state, acc = carry
        h_next, Mk, rr = xs
        out = mm(Mk, jnp.concatenate([x, h_next, rr], axis=0))  # [x_{k+1}; u; (λ_{k+1})]
        state, u, term = scheme.sweep_step(const, out, x, state, rr, want_cost=want_cost)
        return (out[:n], state, acc if term is None else acc + term), (out[:n], u)

    def body(carry, xs):
        x, state, acc, ok, r_ok, bufs = carry
        c, hc, Mc = xs
        rc = _lanes(r, c * T, T + 1)
        rr = jnp.concatenate([rc[:-1], rc[1:]], axis=1)
        (x, state, acc_c), (xc, uc) = jax.lax.scan(step, (x, state, zero), (hc, Mc, rr))
        ok = ok & _finite(xc) & _finite(hc)
        bufs = dict(bufs)
        if want_u:
            ok = ok & _finite(uc)
            if "u" in bufs:
                bufs["u"] = _write(bufs["u"], uc, c * T + scheme.u_ahead)
        if "x" in bufs:
            bufs["x"] = _write(bufs["x"], xc, c * T + 1)
        if "y" in bufs:
            bufs["y"] = _write(bufs["y"], mv(D, xc), c * T + 1)
        return (x, state, acc + acc_c, ok, r_ok & _finite(rc), bufs), None

    ok0 = _finite(h0[None])
    if u0 is not None and want_u:
        ok0 = ok0 & _finite(u0[None])
    carry = (x0, state0, zero, ok0, jnp.ones((B,), bool), bufs)
    (x_N, state, acc, ok, r_ok, bufs), _ = jax.lax.scan(body, carry, xs)
    out = dict(bufs)
    if "x" in out:
        out["x"] = out["x"].at[:, 0].set(x0.T)
    if "y" in out:
        out["y"] = out["y"].at[:, 0].set(mv(D, x0).T)
    if "u" in out:  # the sample the steps do not give: u_0 (continuous) or u_N = u_{N-1}
        out["u"] = out["u"].at[:, 0 if scheme.u_ahead else N].set((u0 if scheme.u_ahead
                                                                    else state).T)
    if want_cost:
        r_N = jnp.moveaxis(r[:, -1], 0, -1)
        out["cost"] = scheme.sweep_cost(core.model, acc, x_N, r_N)
    out["ok"], out["r_ok"] = ok, r_ok
    return out


def staged(core, strat, scheme, maps, r, x0, h_N, h_prev, want) -> dict:
    """The per-reference passes stage by stage (strategies without sweeps): each a pass over
    batch-last ``(N+1, k, B)`` arrays, the outputs then moved to the caller's layout.

    Returns the fields of :func:`lqtjax.core.sweep.forward_sweep` (and ``"h"``)."""
    r = jnp.moveaxis(r, 0, -1)  # (N+1, p, B)
    h = adjoint_pass(strat, maps, r, h_N, h_prev)
    x = forward_pass(strat, maps, h, r, x0)
    u = scheme.control(core.gains, x, h, r) if want & {"u", "cost"} else None
    ok = _finite(x) & _finite(h)
    if u is not None:
        ok &= _finite(u)

    def public(a):  # (N+1, k, B) -> (B, N+1, k)
        return jnp.moveaxis(a, -1, 0)

    pick = {"x": lambda: public(x), "u": lambda: public(u), "h": lambda: public(h),
            "y": lambda: public(mv(core.model.system.D, x)),
            "cost": lambda: scheme.cost(core.model, core.gains, x, u, h, r)}
    fields = {name: pick[name]() for name in pick if name in want}
    return {**fields, "ok": ok, "r_ok": _finite(r)}
