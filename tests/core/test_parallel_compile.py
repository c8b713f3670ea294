"""The parallel strategy's Riccati pass (repeated squaring of the constant element, one traced
level body): its values against a plain numpy loop of the recursion
``R_k = J + A' R_{k+1} (I + C R_{k+1})^-1 A`` (float64 1e-10, float32 1e-5 relative), at N that
are not powers of 2 and at N = 1; its traced program does not grow with N (jaxpr equations
counted, not seconds: the ``lax.associative_scan`` it replaced unrolled ``2 log2 N`` levels)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lqtjax.core.schemes import Element
from lqtjax.core.strategies import Parallel


def element(dtype=np.float64):
    rng = np.random.default_rng(3)
    n, q = 4, 2
    A = np.eye(n) + 0.05 * rng.normal(size=(n, n))  # open loop slightly unstable or stable
    Lc = 0.3 * rng.normal(size=(n, q))
    M = rng.normal(size=(n, n))
    J = 0.1 * M @ M.T
    R_N = np.diag([10.0, 0.0, 10.0, 0.0])
    return A, Lc, J, R_N


def reference(A, Lc, J, R_N, n_steps):
    """numpy loop of the recursion, float64."""
    C = Lc @ Lc.T
    n = A.shape[0]
    R = [R_N]
    for _ in range(n_steps):
        Rn = R[0]
        R.insert(0, J + A.T @ Rn @ np.linalg.solve(np.eye(n) + C @ Rn, A))
    return np.stack(R)


def pass_of(dtype, n_steps):
    A, Lc, J, R_N = (jnp.asarray(a, dtype) for a in element())
    el = Element(A=A, Lc=Lc, J=J, Bb=None, Eta=None)
    return Parallel().riccati(el, R_N, n_steps)


@pytest.mark.parametrize("n_steps", [1, 2, 37, 300])
def test_parallel_riccati_equals_numpy_loop_float64(n_steps):
    want = reference(*element(), n_steps)
    got = np.asarray(pass_of(jnp.float64, n_steps))
    assert got.shape == want.shape
    assert np.max(np.abs(got - want)) / np.max(np.abs(want)) < 1e-10


def test_parallel_riccati_float32():
    want = reference(*element(), 300)
    got = np.asarray(pass_of(jnp.float32, 300))
    assert got.dtype == np.float32
    assert np.max(np.abs(got - want)) / np.max(np.abs(want)) < 1e-5


BOUND = 300  # equations, nested bodies included


def count_eqns(jaxpr) -> int:
    """Equations of ``jaxpr`` and of every jaxpr in its parameters (scan bodies, ...)."""
    total = 0
    for eqn in jaxpr.eqns:
        total += 1
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None and hasattr(inner, "eqns"):
                    total += count_eqns(inner)
                elif hasattr(sub, "eqns"):
                    total += count_eqns(sub)
    return total


def eqn_count(n_steps):
    A, Lc, J, R_N = (jnp.asarray(a) for a in element())

    def f(A, Lc, J, R_N):
        return Parallel().riccati(Element(A=A, Lc=Lc, J=J, Bb=None, Eta=None), R_N, n_steps)

    return count_eqns(jax.make_jaxpr(f)(A, Lc, J, R_N).jaxpr)


def test_parallel_riccati_program_does_not_grow_with_n():
    # 216 measured at every N; the associative scan it replaced: 1897 at N = 4000
    counts = [eqn_count(n) for n in (40, 4000, 100_000)]
    assert counts[0] == counts[1] == counts[2] <= BOUND, counts

