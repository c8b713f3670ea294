"""The fused strategy: the per-reference affine passes as Pallas kernels (Triton on a GPU).

The adjoint ``h_k = Phi_k h_{k+1} + c_k`` and the trajectory ``x_{k+1} = Phi_k x_k + d_k`` are
memory-bound at large batches: each step reads ``n`` numbers per reference and writes ``n``. As
XLA programs (``lax.scan``) every step is a kernel launch (about 8 us on an H100, for 4000 steps);
here one kernel runs the whole recursion:

- a grid over blocks of ``block`` references (the batch axis is the last, contiguous one, so a
  row of a block is one coalesced load);
- each program loops over time (``lax.fori_loop``) with its state as ``n`` row vectors of
  ``(block,)`` in registers; each step reads the shared ``Phi_k`` as ``n^2`` scalars (once,
  before the loop, when ``Phi`` is constant in time: ``(1, n, n)``), its block of ``c_k`` /
  ``d_k``, and writes ``h_k`` / ``x_k``; ``chunk`` steps per iteration, their offsets loaded
  first, so that ``chunk x n`` loads are in flight (the loop is latency-bound otherwise);
- the product ``Phi_k v`` is written as scalar-times-row sums, not ``pl.dot``: there is no matrix
  product, so no TF32 (full float32 on the GPU, float64 where asked), and any ``n`` works (Triton
  needs power-of-2 tensors, ``pl.dot`` 16x16 tiles; only ``block`` must be a power of 2).

The batch is padded with zeros to a multiple of the block (a copy, only when it is not one).
The Riccati pass is shared by the batch: :class:`Fused` runs it by another strategy
(``riccati=``, default :class:`lqtjax.core.strategies.Blocked`).

**Off the GPU** (CPU, TPU) the kernels run in Pallas' interpret mode: exact, and slow (an XLA
loop per grid program). It is there so that the kernels are tested on any machine; ``"auto"``
never picks ``"fused"`` on a CPU. Reverse-mode derivatives go through a ``custom_vjp`` whose
backward runs the transposed recursion with the same kernels (no transpose of ``pallas_call``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import Array
from jax.experimental import pallas as pl

from lqtjax.core.strategies import Blocked, Parallel, Sequential

DEFAULT_BLOCK = 256  # references per program (a power of 2); see experiments/check_pallas_gpu.py
DEFAULT_CHUNK = 8  # the most time steps per loop iteration on a GPU (loaded together)
# The kernel body is unrolled ``chunk x n^2`` times (each term a row FMA, and for a time-varying
# Phi a scalar load): Triton's compile grows far faster than that product. H200, jax 0.11.2,
# N = 4000, B = 1024 (experiments/fused_compile.py): n = 4, constant Phi, chunk 8 (128 terms)
# compiles in 2.8 s; n = 12 chunk 1 (144) in 1.2 s (constant) / 1.7 s (varying); n = 12 chunk 8
# (1152) did not compile in 100 s, which is what made the fused strategy compile for minutes.
DEFAULT_RICCATI = "blocked"  # the strategy of Fused's Riccati pass (see Fused)
_RICCATI = {"sequential": Sequential, "blocked": Blocked, "parallel": Parallel}
UNROLL_BUDGET = 128  # chunk x n^2 (x 2 for a time-varying Phi) at most, by default


def default_chunk(n: int, constant: bool) -> int:
    """Time steps per loop iteration for state size ``n``: the most, up to ``DEFAULT_CHUNK``,
    whose unrolled body stays within ``UNROLL_BUDGET`` terms (at least 1)."""
    terms = n * n * (1 if constant else 2)
    return max(1, min(DEFAULT_CHUNK, UNROLL_BUDGET // terms))


def _compiler_params(num_warps):
    """Triton compiler parameters (they also select the Triton backend over Mosaic GPU)."""
    try:
        from jax.experimental.pallas import triton as pltriton
        return pltriton.CompilerParams(num_warps=num_warps)
    except (ImportError, AttributeError, TypeError):  # an API that moved: use the defaults
        return None


def _interpret() -> bool:
    return jax.default_backend() != "gpu"


def _block_size(batch: int, block: int) -> int:
    """A power of 2, at most ``block``, no larger than ``batch`` needs (but at least 16 or
    ``block``: a GPU warp is 32 threads, and a 1-wide Triton tensor buys nothing)."""
    size = min(16, block)
    while size < min(batch, block):
        size *= 2
    return size


def _affine_kernel(phi_ref, v_ref, s_ref, out_ref, *, n, n_steps, reverse, chunk):
    """One block: ``out[k] = Phi[k] out[k+1] + v[k]`` (reverse) or ``out[k+1] = Phi[k] out[k] +
    v[k]`` (forward), from ``out[N] = s`` resp. ``out[0] = s``.

    Refs: ``phi (K, n, n)`` (K = 1: constant), ``v (N, n, Bb)``, ``s (n, Bb)``,
    ``out (N+1, n, Bb)``. The loop runs ``chunk`` steps per iteration, their ``v`` rows loaded
    first (they do not depend on the state: ``chunk x n`` loads in flight instead of ``n``,
    which hides the memory latency), then the remaining ``N mod chunk`` steps one at a time.
    """
    constant = phi_ref.shape[0] == 1
    phi0 = [[phi_ref[0, i, j] for j in range(n)] for i in range(n)] if constant else None

    def load_phi(k):
        return phi0 if constant else [[phi_ref[k, i, j] for j in range(n)] for i in range(n)]

    def write(k, rows):
        for i in range(n):
            out_ref[k, i, :] = rows[i]

    def step(k, state, v_rows):  # (17) / (19): one step of the affine map
        P = load_phi(k)
        new = tuple(v_rows[i] + sum(P[i][j] * state[j] for j in range(n)) for i in range(n))
        write(k if reverse else k + 1, new)
        return new

    def run(k0, state, length):  # steps k0 .. k0 + length - 1, in the recursion's order
        rows = [[v_ref[k0 + l, i, :] for i in range(n)] for l in range(length)]
        for l in (reversed(range(length)) if reverse else range(length)):
            state = step(k0 + l, state, rows[l])
        return state

    n_chunks, rest = divmod(n_steps, chunk)
    state = tuple(s_ref[i, :] for i in range(n))
    write(n_steps if reverse else 0, state)
    if reverse:  # chunks from the end down to ``rest``, then steps rest-1 .. 0
        state = jax.lax.fori_loop(
            0, n_chunks, lambda t, h: run(n_steps - (t + 1) * chunk, h, chunk), state)
        jax.lax.fori_loop(0, rest, lambda t, h: run(rest - 1 - t, h, 1), state)
    else:  # chunks from 0, then the last ``rest`` steps
        state = jax.lax.fori_loop(0, n_chunks, lambda t, x: run(t * chunk, x, chunk), state)
        jax.lax.fori_loop(0, rest, lambda t, x: run(n_chunks * chunk + t, x, 1), state)


def affine_scan(Phi: Array, v: Array, s: Array, *, reverse: bool, block: int = DEFAULT_BLOCK,
                num_warps: int | None = 4, chunk: int | None = None,
                interpret: bool | None = None) -> Array:
    """The affine recursion over time as one Pallas kernel, batch-last.

    Args:
        Phi: ``(N, n, n)`` step matrices, or ``(1, n, n)`` constant in time.
        v: ``(N, n, B)`` offsets.
        s: ``(n, B)`` the value at the end (``reverse``) or the start.
        reverse: ``True``: ``out_k = Phi_k out_{k+1} + v_k`` from ``out_N = s``;
            ``False``: ``out_{k+1} = Phi_k out_k + v_k`` from ``out_0 = s``.
        block: references per program, a power of 2.
        num_warps: Triton warps per program (GPU only).
        chunk: time steps per loop iteration (their offsets are loaded together); default
            :func:`default_chunk` compiled, 1 interpreted (where it only lengthens the trace).
        interpret: run in Pallas' interpret mode; default: off the GPU.

    Returns:
        ``(N+1, n, B)``.
    """
    n_steps, n, batch = v.shape
    if Phi.shape not in ((n_steps, n, n), (1, n, n)) or s.shape != (n, batch):
        raise ValueError(f"affine_scan: Phi must be ({n_steps}, {n}, {n}) or (1, {n}, {n}) and "
                         f"s ({n}, {batch}) for v {v.shape}; got Phi {Phi.shape}, s {s.shape}")
    if block < 1 or block & (block - 1):
        raise ValueError(f"affine_scan: block must be a power of 2, got {block}")
    interpret = _interpret() if interpret is None else interpret
    bb = _block_size(batch, block)
    padded = -(-batch // bb) * bb
    if padded != batch:
        v = jnp.pad(v, ((0, 0), (0, 0), (0, padded - batch)))
        s = jnp.pad(s, ((0, 0), (0, padded - batch)))
    K = Phi.shape[0]
    if chunk is None:
        chunk = 1 if interpret else default_chunk(n, K == 1)
    if chunk < 1:
        raise ValueError(f"affine_scan: chunk must be a positive int, got {chunk}")
    kernel = functools.partial(_affine_kernel, n=n, n_steps=n_steps, reverse=reverse,
                               chunk=chunk)
    out = pl.pallas_call(
        kernel,
        out_shape=jax.ShapeDtypeStruct((n_steps + 1, n, padded), v.dtype),
        grid=(padded // bb,),
        in_specs=[pl.BlockSpec((K, n, n), lambda b: (0, 0, 0)),
                  pl.BlockSpec((n_steps, n, bb), lambda b: (0, 0, b)),
                  pl.BlockSpec((n, bb), lambda b: (0, b))],
        out_specs=pl.BlockSpec((n_steps + 1, n, bb), lambda b: (0, 0, b)),
        interpret=interpret,
        compiler_params=None if interpret else _compiler_params(num_warps),
        name="lqtjax_affine_reverse" if reverse else "lqtjax_affine_forward",
    )(Phi.astype(v.dtype), v, s.astype(v.dtype))
    return out[..., :batch] if padded != batch else out


def _sum_phi_grad(g: Array, states: Array, K: int) -> Array:
    """``sum_b g_k states_k'`` per step, ``(N, n, n)``; summed over time when ``K = 1``."""
    gP = jnp.einsum("kib,kjb->kij", g, states, precision=jax.lax.Precision.HIGHEST)
    return jnp.sum(gP, axis=0, keepdims=True) if K == 1 else gP


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5, 6, 7))
def _scan(Phi, v, s, reverse, block, num_warps, chunk, interpret):
    return affine_scan(Phi, v, s, reverse=reverse, block=block, num_warps=num_warps,
                       chunk=chunk, interpret=interpret)


def _scan_fwd(Phi, v, s, reverse, block, num_warps, chunk, interpret):
    out = _scan(Phi, v, s, reverse, block, num_warps, chunk, interpret)
    return out, (Phi, out)


def _scan_bwd(reverse, block, num_warps, chunk, interpret, res, g):
    # the recursion is linear in (v, s) and its transpose runs the other way in time with Phi':
    # reverse: lam_0 = g_0, lam_{k+1} = Phi_k' lam_k + g_{k+1}; d v_k = lam_k, d s = lam_N
    Phi, out = res
    PhiT = jnp.swapaxes(Phi, -1, -2)
    kw = dict(block=block, num_warps=num_warps, chunk=chunk, interpret=interpret)
    if reverse:
        lam = _scan(PhiT, g[1:], g[0], False, **kw)
        dv, ds = lam[:-1], lam[-1]
        dPhi = _sum_phi_grad(dv, out[1:], Phi.shape[0])
    else:  # lam_N = g_N, lam_k = Phi_k' lam_{k+1} + g_k; d v_k = lam_{k+1}, d s = lam_0
        lam = _scan(PhiT, g[:-1], g[-1], True, **kw)
        dv, ds = lam[1:], lam[0]
        dPhi = _sum_phi_grad(dv, out[:-1], Phi.shape[0])
    return dPhi.astype(Phi.dtype), dv, ds


_scan.defvjp(_scan_fwd, _scan_bwd)


class Fused:
    """Pallas kernels for the per-reference passes; the shared Riccati pass by another strategy.

    Args:
        block: references per program (a power of 2).
        num_warps: Triton warps per program.
        chunk: time steps per loop iteration (default: see :func:`affine_scan`).
        interpret: force (True) or forbid (False) interpret mode; default: off the GPU.
        riccati: the strategy of the Riccati pass, ``"blocked"`` (default
            ``DEFAULT_RICCATI``), ``"sequential"`` or ``"parallel"``. The pass is shared by the
            batch, but on a GPU a ``lax.scan`` of N = 4000 matrix steps is latency-bound
            (about 0.4 s at 6 DOF on an H200, against 4-40 ms for the fused passes at
            B = 1024: ``experiments/fused_compile.py``), so it is not the sequential one.
    """

    name = "fused"
    constant_phi = True  # backward/forward take Phi (1, n, n): loaded once per program

    def __init__(self, block: int = DEFAULT_BLOCK, num_warps: int | None = 4,
                 chunk: int | None = None, interpret: bool | None = None,
                 riccati: str | None = None):
        riccati = DEFAULT_RICCATI if riccati is None else riccati
        if riccati not in _RICCATI:
            raise ValueError(f"Fused: riccati must be one of {tuple(_RICCATI)}, got {riccati!r}")
        self.riccati_strategy = riccati
        if block < 1 or block & (block - 1):
            raise ValueError(f"Fused: block must be a power of 2, got {block}")
        if chunk is not None and chunk < 1:
            raise ValueError(f"Fused: chunk must be a positive int, got {chunk}")
        self.block, self.num_warps, self.chunk = block, num_warps, chunk
        self.interpret = interpret

    def riccati(self, element, R_final: Array, n_steps: int) -> Array:
        """``(N+1, n, n)`` R_k by the ``riccati`` strategy (shared by the batch: no kernel)."""
        return _RICCATI[self.riccati_strategy]().riccati(element, R_final, n_steps)

    def _run(self, Phi, v, s, reverse):
        return _scan(Phi, v, s, reverse, self.block, self.num_warps, self.chunk, self.interpret)

    def backward(self, Phi: Array, c: Array, h_final: Array) -> Array:
        """``h_k = Phi[k] h_{k+1} + c[k]``: ``Phi (N or 1, n, n)``, ``c (N, n, B)``, ``h_N (n, B)``.
        """
        return self._run(Phi, c, h_final, True)

    def forward(self, Phi: Array, d: Array, x0: Array) -> Array:
        """``x_{k+1} = Phi[k] x_k + d[k]``: ``Phi (N or 1, n, n)``, ``d (N, n, B)``, ``x0 (n, B)``.
        """
        return self._run(Phi, d, x0, False)
