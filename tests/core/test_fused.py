"""strategy="fused" (lqtjax.core.fused): the Pallas affine passes equal sequential's ``lax.scan``.

On this CPU the kernels run in Pallas' interpret mode, the same kernel code as on a GPU (there
compiled by Triton; ``experiments/check_pallas_gpu.py`` checks it there). Tiny sizes: N = 37
steps, B = 5 references with blocks of 4 (two programs, the second padded), n = 3; the passes
with 4 time steps per loop iteration (9 chunks and a remainder; the GPU's default is 8),
elsewhere 1 (the interpreted default: shorter traces).

- ``backward``/``forward`` against ``Sequential`` (an independent code path: ``lax.scan`` of a
  broadcast product), time-varying and constant ``Phi``: 1e-12 in float64, 1e-6 in float32;
- their gradients (the ``custom_vjp``, whose backward runs the transposed recursion with the
  same kernels) against ``Sequential``'s autodiff;
- the GPU path lowers to one Triton kernel for a CUDA target (cross-platform lowering, no GPU
  needed; compiling the Triton IR to PTX needs a GPU: ``experiments/check_pallas_gpu.py``);
- ``lqt.solve(..., strategy="fused")`` against sequential: continuous finite and discrete infinite
  horizon (constant ``Phi``), with S and x0, in float64 (float32 is covered by the passes: the
  rest of the solve is the same code for every strategy).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core.fused import DEFAULT_CHUNK, UNROLL_BUDGET, Fused, affine_scan, default_chunk
from lqtjax.core.solve import choose
from lqtjax.core.strategies import STRATEGIES, Sequential

N, n, B, BLOCK, CHUNK = 37, 3, 5, 4, 4  # N = 9 chunks of 4 steps and one step more


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape and np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def arrays():
    rng = np.random.default_rng(8)
    Phi = 0.6 * rng.standard_normal((N, n, n)) / np.sqrt(n) + 0.4 * np.eye(n)
    return Phi, rng.standard_normal((N, n, B)), rng.standard_normal((n, B))


def passes(strategy, Phi, v, s):
    return strategy.backward(Phi, v, s), strategy.forward(Phi, v, s)


@pytest.fixture(scope="module")
def scans(arrays):
    """Fused and sequential passes, float64 and float32, time-varying and constant Phi."""
    fused = Fused(block=BLOCK, chunk=CHUNK)

    @jax.jit
    def run(Phi, v, s):
        const = Phi[:1]
        return {"varying": (passes(fused, Phi, v, s), passes(Sequential(), Phi, v, s)),
                "constant": (passes(fused, const, v, s),
                             passes(Sequential(), jnp.broadcast_to(const, Phi.shape), v, s))}

    return {dtype: run(*(jnp.asarray(a, dtype) for a in arrays))
            for dtype in (jnp.float64, jnp.float32)}


@pytest.mark.parametrize("dtype,tol", [(jnp.float64, 1e-12), (jnp.float32, 1e-6)])
@pytest.mark.parametrize("phi", ["varying", "constant"])
def test_fused_passes_equal_sequential(scans, dtype, tol, phi):
    (h, x), (h_ref, x_ref) = scans[dtype][phi]
    assert h.shape == x.shape == (N + 1, n, B) and h.dtype == x.dtype == dtype
    assert rel(h, h_ref) <= tol and rel(x, x_ref) <= tol, (rel(h, h_ref), rel(x, x_ref))
    assert np.array_equal(h[-1], np.asarray(scans[dtype][phi][1][0][-1]))  # h_N = s exactly


@pytest.mark.parametrize("phi", ["varying", "constant"])
def test_fused_gradients_equal_sequential(arrays, phi):
    Phi, v, s = (jnp.asarray(a) for a in arrays)
    Phi = Phi if phi == "varying" else Phi[:1]
    w = jnp.asarray(np.random.default_rng(1).standard_normal((N + 1, n, B)))

    def loss(strategy, P, v, s):
        if strategy == "sequential":
            strat, P = Sequential(), jnp.broadcast_to(P, (N, n, n))
        else:
            strat = Fused(block=BLOCK)
        return jnp.sum(w * strat.backward(P, v, s)) + jnp.sum(w ** 2 * strat.forward(P, v, s))

    grad = jax.jit(jax.grad(loss, argnums=(1, 2, 3)), static_argnums=0)
    got, want = grad("fused", Phi, v, s), grad("sequential", Phi, v, s)
    for g, g_ref in zip(got, want, strict=True):
        assert g.shape == g_ref.shape and rel(g, g_ref) <= 1e-12


def test_fused_is_registered_and_checks_its_arguments():
    assert "fused" in STRATEGIES and choose("fused").name == "fused"
    with pytest.raises(ValueError, match="block must be a power of 2, got 3"):
        Fused(block=3)
    with pytest.raises(ValueError, match=r"Phi must be \(4, 2, 2\) or \(1, 2, 2\)"):
        affine_scan(jnp.zeros((3, 2, 2)), jnp.zeros((4, 2, 5)), jnp.zeros((2, 5)), reverse=True)


def test_default_chunk_keeps_the_unrolled_kernel_small():
    """Triton's compile explodes with the unrolled body (n = 12, chunk 8 did not compile in 100 s
    on an H200): the default chunk keeps ``chunk n^2`` (twice that for a varying Phi) within the
    budget, and is the largest such chunk up to DEFAULT_CHUNK."""
    for n_ in range(1, 20):
        for constant in (True, False):
            c = default_chunk(n_, constant)
            terms = n_ * n_ * (1 if constant else 2)
            assert 1 <= c <= DEFAULT_CHUNK
            assert c == 1 or c * terms <= UNROLL_BUDGET
            assert c == DEFAULT_CHUNK or (c + 1) * terms > UNROLL_BUDGET
    assert default_chunk(12, True) == default_chunk(12, False) == 1
    assert default_chunk(2, False) == DEFAULT_CHUNK


def plant():
    rng = np.random.default_rng(3)
    M = rng.standard_normal((3, 3))
    A = M - (np.max(np.linalg.eigvals(M).real) + 0.5) * np.eye(3)  # Hurwitz
    system = lqt.LinearSystem(A, rng.standard_normal((3, 1)), rng.standard_normal((2, 3)))
    weights = lqt.Weights(Q=np.diag([30.0, 10.0]), P=np.array([[1.0]]), S=np.diag([4.0, 2.0]))
    t = 0.02 * np.arange(N + 1)
    r = np.stack([np.sin(t * (1 + k)) for k in range(2)], -1)
    r = r[None] * np.arange(1, 4)[:, None, None]  # (3, N+1, 2)
    return system, weights, r, rng.standard_normal((3, 3))


def test_solve_fused_equals_sequential():
    """float64; both methods, a finite horizon and the constant-Phi path (infinite)."""
    system, weights, r, x0 = plant()
    cases = (("continuous", "finite"), ("discrete", "infinite"))

    @jax.jit
    def run(system, weights, r, x0):
        return {(m, h, s): lqt.solve(system, weights, r, 0.02, x0, method=m, horizon=h,
                                     strategy=s, outputs=("x", "u", "h"))
                for m, h in cases for s in ("sequential", "fused")}

    sols = run(system, weights, r, x0)
    for m, h in cases:
        seq, fus = sols[m, h, "sequential"], sols[m, h, "fused"]
        assert np.all(np.asarray(fus.status) == 0) and np.all(np.asarray(seq.status) == 0)
        for field in ("x", "u", "h"):
            a, b = getattr(fus, field), getattr(seq, field)
            assert a.shape == b.shape == (3, N + 1, a.shape[-1]) and rel(a, b) <= 1e-12, (
                m, h, field, rel(a, b))


@pytest.mark.parametrize("reverse", [True, False])
def test_kernels_lower_to_triton_without_a_gpu(reverse):
    """The GPU path (interpret off) lowers through Pallas' Triton rules (power-of-2 blocks,
    scalar loads of Phi, the time loop) for a CUDA target: checked here without a GPU."""
    def f(P, c, s):
        return affine_scan(P, c, s, reverse=reverse, block=4, interpret=False)  # the default chunk

    for K in (N, 1):
        args = (jax.ShapeDtypeStruct((K, n, n), jnp.float32),
                jax.ShapeDtypeStruct((N, n, B), jnp.float32),
                jax.ShapeDtypeStruct((n, B), jnp.float32))
        try:
            text = jax.jit(f).trace(*args).lower(lowering_platforms=("cuda",)).as_text()
        except (ImportError, NotImplementedError) as err:  # a jaxlib without the Triton dialect
            pytest.skip(f"no Triton lowering in this jaxlib: {err}")
        # one Triton kernel over two programs (B = 5 references in blocks of 4)
        assert text.count("custom_call @__gpu$xla.gpu.triton") == 1, text[:2000]
        assert "grid_x = 2 : i32" in text
