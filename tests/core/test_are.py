"""Tests for lqtjax.core.are: CARE/DARE against SciPy, the double integrator, derivatives,
transforms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from lqtjax.core import are

# Shapes (n, m) from 1 to 8 and 1 to 3; several seeds each (one compilation per shape and kind).
SHAPES = [(1, 1), (2, 1), (4, 3), (8, 2)]
SEEDS = range(4)
SOLVERS = {
    "continuous": (are.solve_continuous_are, scipy.linalg.solve_continuous_are, are.care_residual),
    "discrete": (are.solve_discrete_are, scipy.linalg.solve_discrete_are, are.dare_residual),
}
JITTED = {kind: jax.jit(solve) for kind, (solve, _, _) in SOLVERS.items()}


def random_system(n, m, seed, psd_rank=None):
    """Random ``(A, B, Q, R)``, ``A`` mostly unstable; ``Q = C'C`` of rank ``psd_rank`` or PD."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    if psd_rank is None:
        L = rng.standard_normal((n, n))
        Q = L @ L.T + 0.1 * np.eye(n)
    else:
        C = rng.standard_normal((psd_rank, n))
        Q = C.T @ C
    M = rng.standard_normal((m, m))
    R = M @ M.T + np.eye(m)
    return A, B, Q, R


def rel_err(X, Y):
    return float(np.linalg.norm(np.asarray(X) - np.asarray(Y)) / np.linalg.norm(np.asarray(Y)))


def closed_loop_radius(kind, A, B, R, X):
    """Spectral abscissa (continuous) or spectral radius (discrete) of the closed loop."""
    if kind == "continuous":
        return np.linalg.eigvals(A - B @ np.linalg.solve(R, B.T @ X)).real.max()
    return np.abs(np.linalg.eigvals(A - B @ np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A))).max()


@pytest.mark.parametrize("kind", SOLVERS)
@pytest.mark.parametrize(("n", "m"), SHAPES)
def test_matches_scipy(kind, n, m):
    _, reference, residual = SOLVERS[kind]
    for seed in SEEDS:
        for psd_rank in (None, 1):
            A, B, Q, R = random_system(n, m, seed, psd_rank)
            X = np.asarray(JITTED[kind](A, B, Q, R))
            assert X.dtype == np.float64 and X.shape == (n, n)
            assert rel_err(X, reference(A, B, Q, R)) < 1e-8, (seed, psd_rank)
            F = residual(X, A, B, Q, R)
            assert np.linalg.norm(F) < 1e-12 * np.linalg.norm(X) * (1 + np.linalg.norm(A)) ** 2
            np.testing.assert_array_equal(X, X.T)
            assert closed_loop_radius(kind, A, B, R, X) < (0 if kind == "continuous" else 1)


def test_double_integrator_gains():
    """Eqs. (33)-(34) with ``q = 1e4``, ``p = 1``: ``K = (sqrt(q/p), sqrt(2 sqrt(q/p)))``."""
    q, p = 1e4, 1.0
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    X = JITTED["continuous"](A, B, np.diag([q, 0.0]), np.array([[p]]))
    K = (B.T @ X / p)[0]
    np.testing.assert_allclose(K, [np.sqrt(q / p), np.sqrt(2 * np.sqrt(q / p))], rtol=1e-10)
    np.testing.assert_allclose(K, [100.0, np.sqrt(200.0)], rtol=1e-10)


def test_unobserved_unstable_modes():
    """``Q = 0``, unstable ``A``: both mirror the poles (the SDA alone would give ``X = 0``)."""
    A, B, Q, R = (
        np.array([[1.0, 1.0], [0.0, 2.0]]),
        np.array([[0.0], [1.0]]),
        np.zeros((2, 2)),
        np.eye(1),
    )
    X = np.asarray(JITTED["continuous"](A, B, Q, R))
    assert rel_err(X, scipy.linalg.solve_continuous_are(A, B, Q, R)) < 1e-12
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A - B @ B.T @ X).real), [-2, -1])
    A = A + 0.5 * np.eye(2)  # eigenvalues 1.5, 2: off the unit circle
    assert are.is_detectable(A, Q, discrete=True)
    assert not are.is_detectable(A, Q, discrete=True, boundary_only=False)
    X = np.asarray(JITTED["discrete"](A, B, Q, R))
    assert rel_err(X, scipy.linalg.solve_discrete_are(A, B, Q, R)) < 1e-10
    assert closed_loop_radius("discrete", A, B, R, X) < 1


def _objective(solve, W, eps=1e-1):
    """Scalar ``sum(X * W)`` of ``X(A, B, L L' + eps I + S, M M' + eps I)``.

    ``L`` and ``M`` perturb Q and R symmetrically; ``S`` (zero) perturbs Q unsymmetrically,
    of which the solvers use only the symmetric part.
    """

    def f(A, B, L, M, S):
        Q = L @ L.T + eps * jnp.eye(L.shape[0]) + S
        R = M @ M.T + eps * jnp.eye(M.shape[0])
        return jnp.sum(solve(A, B, Q, R) * W)

    return f


@pytest.mark.parametrize("kind", SOLVERS)
def test_grad_matches_finite_differences_and_jacfwd(kind):
    n, m = 4, 3  # a shape already compiled for the primal
    rng = np.random.default_rng(10)
    A, B, _, _ = random_system(n, m, 10)
    L, M = rng.standard_normal((n, n)), rng.standard_normal((m, m)) + 2 * np.eye(m)
    params = (A, B, L, M, np.zeros((n, n)))
    f = _objective(JITTED[kind], rng.standard_normal((n, n)))
    argnums = tuple(range(len(params)))
    grads = jax.jit(jax.grad(f, argnums=argnums))(*params)
    np.testing.assert_allclose(grads[4], grads[4].T, rtol=1e-12)  # dX/dS only through sym(S)
    h = 1e-5
    for i, (p, g) in enumerate(zip(params, grads, strict=True)):
        for _ in range(3):
            V = rng.standard_normal(p.shape)
            plus = [q + h * V if j == i else q for j, q in enumerate(params)]
            minus = [q - h * V if j == i else q for j, q in enumerate(params)]
            fd = float(f(*plus) - f(*minus)) / (2 * h)
            ad = float(jnp.sum(g * V))
            assert abs(ad - fd) <= 1e-6 * max(abs(fd), 1.0), (i, ad, fd)
    fwd = jax.jit(jax.jacfwd(f, argnums=argnums))(*params)
    for r, g in zip(grads, fwd, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-9, atol=1e-9 * np.abs(r).max())


@pytest.mark.parametrize("kind", SOLVERS)
def test_vmap_over_q_equals_loop(kind):
    """``jit(vmap(solve))`` over a batch of Q equals a Python loop of single solves."""
    A, B, _, R = random_system(4, 3, 14)
    rng = np.random.default_rng(15)
    Ls = rng.standard_normal((5, 4, 4))
    Qs = Ls @ Ls.transpose(0, 2, 1) + 0.1 * np.eye(4)
    batched = jax.jit(jax.vmap(JITTED[kind], in_axes=(None, None, 0, None)))(A, B, Qs, R)
    looped = np.stack([JITTED[kind](A, B, Q, R) for Q in Qs])
    np.testing.assert_allclose(batched, looped, rtol=1e-10, atol=0)


@pytest.mark.parametrize("kind", SOLVERS)
def test_jit_does_not_recompile(kind):
    solve = jax.jit(SOLVERS[kind][0])
    A, B, Q, R = random_system(2, 1, 16)
    solve(A, B, Q, R)
    size = solve._cache_size()
    X = solve(A + 0.01, B, 2 * Q, R)
    assert solve._cache_size() == size
    assert rel_err(X, SOLVERS[kind][1](A + 0.01, B, 2 * Q, R)) < 1e-8


@pytest.mark.parametrize("kind", SOLVERS)
def test_float32_follows_input(kind):
    n, m = 4, 3
    for seed in SEEDS:
        A, B, Q, R = random_system(n, m, seed)
        A = A / np.sqrt(n)  # keep X well conditioned: float32 accuracy is ~ cond * eps
        X32 = JITTED[kind](*(np.asarray(M, np.float32) for M in (A, B, Q, R)))
        assert X32.dtype == jnp.float32
        assert rel_err(X32, JITTED[kind](A, B, Q, R)) < 1e-4, seed


def test_detectability_marginal_mode_unobserved():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])  # double integrator: both modes at 0
    assert are.is_detectable(A, np.diag([1.0, 0.0]))  # position observed
    assert not are.is_detectable(A, np.diag([0.0, 1.0]))  # position unobserved
    A = np.diag([1.0, -2.0, 0.0])
    assert are.is_detectable(A, np.diag([0.0, 0.0, 1.0]))  # unstable mode unobserved: fine
    assert not are.is_detectable(A, np.diag([0.0, 0.0, 1.0]), boundary_only=False)
    assert not are.is_detectable(np.diag([1.0, -1.0]), np.diag([0.0, 1.0]), discrete=True)


def test_stabilizability_unstable_uncontrollable_mode():
    A = np.diag([1.0, -1.0])
    assert not are.is_stabilizable(A, np.array([[0.0], [1.0]]))
    assert are.is_stabilizable(A, np.array([[1.0], [0.0]]))  # the stable mode needs no input
    assert not are.is_stabilizable(np.diag([1.0, 0.5]), [[0.0], [1.0]], discrete=True)
    assert are.is_stabilizable(np.diag([0.5, 2.0]), [[0.0], [1.0]], discrete=True)


@pytest.mark.parametrize(("n", "m"), SHAPES)
@pytest.mark.parametrize("seed", SEEDS)
def test_checks_accept_random_systems(n, m, seed):
    A, B, Q, _ = random_system(n, m, seed, psd_rank=1)
    for discrete in (False, True):
        assert are.is_stabilizable(A, B, discrete=discrete)
        assert are.is_detectable(A, Q, discrete=discrete)
        assert are.is_detectable(A, Q, discrete=discrete, boundary_only=False)


def test_shape_errors_are_raised_at_trace_time():
    A, B, Q, R = random_system(3, 2, 0)
    with pytest.raises(ValueError, match="R must have shape"):
        are.solve_continuous_are(A, B, Q, np.eye(3))
    with pytest.raises(ValueError, match="A must have shape"):
        jax.jit(are.solve_discrete_are)(A[:2], B, Q, R)
