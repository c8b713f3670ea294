"""Robustness of lqtjax.core.are on hard problems, against SciPy; certificates; scale-free PBH
tests."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from lqtjax.core import are

SHAPES = [(2, 1), (4, 2), (6, 3)]
SOLVE = {
    "continuous": jax.jit(lambda *p: are.solve_continuous_are(*p, return_info=True)),
    "discrete": jax.jit(lambda *p: are.solve_discrete_are(*p, return_info=True)),
}
REFERENCE = {
    "continuous": scipy.linalg.solve_continuous_are,
    "discrete": scipy.linalg.solve_discrete_are,
}


def _spd(rng, k, rank=None):
    C = rng.standard_normal((k if rank is None else rank, k))
    return C.T @ C + (0.1 * np.eye(k) if rank is None else 0)


def _with_poles(rng, n, real_parts):
    """``T S T^-1`` with 2x2 blocks ``[[a, w], [-w, a]]`` (and a 1x1 ``a`` if ``n`` is odd)."""
    S = np.zeros((n, n))
    for i in range(0, n - 1, 2):
        a, w = real_parts[i // 2], rng.uniform(0.1, 2)
        S[i : i + 2, i : i + 2] = [[a, w], [-w, a]]
    if n % 2:
        S[-1, -1] = real_parts[-1]
    T = rng.standard_normal((n, n)) + 2 * np.eye(n)
    return T @ S @ np.linalg.inv(T)


def zoh(A, B, dt):
    n, m = B.shape
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * dt)
    return E[:n, :n], E[:n, n:]


def problem(kind, family, n, m, seed):
    """``(A, B, Q, R)`` of one hard family; discrete ones are ZOH samplings where relevant."""
    rng = np.random.default_rng([seed, n, m, sum(map(ord, family)), kind == "discrete"])
    B = rng.standard_normal((n, m))
    Q, R = _spd(rng, n, rank=rng.integers(1, n + 1)), _spd(rng, m)
    if family == "generic":
        A = rng.standard_normal((n, n))
    elif family == "near_boundary":  # open-loop poles within 1e-6..1e-3 of the boundary
        A = _with_poles(rng, n, rng.choice([-1, 1], n) * 10 ** rng.uniform(-6, -3, n))
        if kind == "discrete":
            A = scipy.linalg.expm(A)
    elif family == "weights":  # Q / R ratio 1e-6..1e10
        A = rng.standard_normal((n, n))
        Q = Q * 10 ** rng.uniform(-6, 10)
    elif family == "slow_fast":  # slow lightly damped plant, sampled fast (dt 1e-4..1e-2)
        A = _with_poles(rng, n, -(10 ** rng.uniform(-4, -1, n))) * 10 ** rng.uniform(-2, 0)
        Q = Q * 10 ** rng.uniform(0, 6)
        if kind == "discrete":
            dt = 10 ** rng.uniform(-4, -2)
            A, B = zoh(A, B, dt)
            Q, R = dt * Q, dt * R
    elif family == "weak_modes":  # the issue's kind: slow oscillators, velocities weighted only
        k = (n + 1) // 2
        A = np.zeros((n, n))
        for i in range(0, n - 1, 2):
            w, zeta = 10 ** rng.uniform(-2, 0), 10 ** rng.uniform(-3, -1)
            A[i : i + 2, i : i + 2] = [[0, 1], [-(w**2), -2 * zeta * w]]
        if n % 2:
            A[-1, -1] = -(10 ** rng.uniform(-4, -1))
        D = np.zeros((k, n))
        D[np.arange(k), np.minimum(2 * np.arange(k) + 1, n - 1)] = 1
        B = np.zeros((n, m))
        B[np.minimum(2 * np.arange(m) + 1, n - 1), np.arange(m)] = 1
        B += 0.01 * rng.standard_normal((n, m))
        Q = D.T @ np.diag(10 ** rng.uniform(0, 8, k)) @ D
        R = R * 10 ** rng.uniform(-4, 0)
        if kind == "discrete":
            dt = 10 ** rng.uniform(-4, -2)
            A, B = zoh(A, B, dt)
            Q, R = dt * Q, dt * R
    else:
        raise ValueError(family)
    return A, B, Q, R


FAMILIES = ["generic", "near_boundary", "weights", "slow_fast", "weak_modes"]


def closed_loop(kind, A, B, R, X):
    if kind == "continuous":
        return A - B @ np.linalg.solve(R, B.T @ X)
    return A - B @ np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)


def margin(kind, A_cl):
    lam = np.linalg.eigvals(A_cl)
    return -lam.real.max() if kind == "continuous" else 1 - np.abs(lam).max()


def rel_err(X, Y):
    return float(np.linalg.norm(np.asarray(X) - np.asarray(Y)) / np.linalg.norm(Y))


def trusted_reference(kind, A, B, Q, R):
    """SciPy's X if its closed loop is stable, else ``None`` (the problem is then skipped)."""
    try:
        X = REFERENCE[kind](A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        return None
    return X if np.all(np.isfinite(X)) and margin(kind, closed_loop(kind, A, B, R, X)) > 0 else None


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("kind", SOLVE)
def test_hard_problems_match_scipy(kind, family):
    """24 problems per (kind, family): certified, within 1e-6 of SciPy, stabilising."""
    checked = 0
    for n, m in SHAPES:
        for seed in range(8):
            A, B, Q, R = problem(kind, family, n, m, seed)
            reference = trusted_reference(kind, A, B, Q, R)
            if reference is None:
                continue
            X, ok = SOLVE[kind](A, B, Q, R)
            X = np.asarray(X)
            assert bool(ok), (n, m, seed)
            assert rel_err(X, reference) < 1e-6, (n, m, seed, rel_err(X, reference))
            assert margin(kind, closed_loop(kind, A, B, R, X)) > 0, (n, m, seed)
            np.testing.assert_array_equal(X, X.T)
            checked += 1
    assert checked >= 20


def issue_example():
    """Slow lightly damped plant, velocity weighted, sampled at 1 ms (lqtjax's discretisation)."""
    from lqtjax.core.discretize import zoh as lqtjax_zoh

    A, B = np.array([[0.0, 1.0], [-0.01, -0.01]]), np.array([[0.0], [1.0]])
    D, dt = np.array([[0.0, 1.0]]), 1e-3
    Ad, Bd = (np.asarray(M) for M in lqtjax_zoh(jnp.asarray(A), jnp.asarray(B), dt))
    return Ad, Bd, dt * D.T @ (1e4 * D), dt * np.array([[1e-2]])


def test_issue_example_discrete():
    """Was 150x off SciPy, silently: the doubling stopped on a stalled change of ``H_k``."""
    Ad, Bd, Qd, Pd = issue_example()
    reference = scipy.linalg.solve_discrete_are(Ad, Bd, Qd, Pd)
    for solve in (are.solve_discrete_are, jax.jit(are.solve_discrete_are)):
        X = np.asarray(solve(Ad, Bd, Qd, Pd))
        assert rel_err(X, reference) < 1e-8
        assert 0 < margin("discrete", closed_loop("discrete", Ad, Bd, Pd, X))
    assert bool(are.dare_certificate(X, Ad, Bd, Qd, Pd))


def anti_stabilising(kind, A, B, Q, R):
    """The solution whose closed loop has all poles unstable (SciPy ordered Schur / QZ)."""
    n = A.shape[0]
    G = B @ np.linalg.solve(R, B.T)
    if kind == "continuous":
        H = np.block([[A, -G], [-Q, -A.T]])
        _, U, _ = scipy.linalg.schur(H, sort="rhp")
    else:
        L = np.block([[A, np.zeros((n, n))], [-Q, np.eye(n)]])
        M = np.block([[np.eye(n), G], [np.zeros((n, n)), A.T]])
        *_, U = scipy.linalg.ordqz(L, M, sort="ouc", output="real")
        U = U[:, :n]
    X = U[n:, :n] @ np.linalg.inv(U[:n, :n])
    return 0.5 * (X + X.T)


CERTIFICATE = {"continuous": are.care_certificate, "discrete": are.dare_certificate}


@pytest.mark.parametrize("kind", SOLVE)
def test_certificate_accepts_scipy_rejects_wrong(kind):
    certify = jax.jit(CERTIFICATE[kind])
    residual = are.care_residual if kind == "continuous" else are.dare_residual
    for n, m in SHAPES:
        for seed in range(4):
            A, B, Q, R = problem(kind, "generic", n, m, seed)
            Q = Q + 0.1 * np.eye(n)  # PD: the anti-stabilising solution is well defined
            X = REFERENCE[kind](A, B, Q, R)
            assert bool(certify(X, A, B, Q, R)), (n, m, seed)
            Y = anti_stabilising(kind, A, B, Q, R)
            assert np.linalg.norm(residual(Y, A, B, Q, R)) < 1e-6 * np.linalg.norm(Y)  # a root
            assert margin(kind, closed_loop(kind, A, B, R, Y)) < 0
            assert not bool(certify(Y, A, B, Q, R)), (n, m, seed)
            assert not bool(certify(X * (1 + 1e-4), A, B, Q, R))
            assert not bool(certify(np.full_like(X, np.nan), A, B, Q, R))
            assert not bool(certify(np.zeros_like(X), A, B, Q, R))
    # batched under vmap: one good, one anti-stabilising
    A, B, Q, R = problem(kind, "generic", 4, 2, 0)
    Q = Q + 0.1 * np.eye(4)
    Xs = np.stack([REFERENCE[kind](A, B, Q, R), anti_stabilising(kind, A, B, Q, R)])
    oks = jax.jit(jax.vmap(CERTIFICATE[kind], in_axes=(0, None, None, None, None)))(Xs, A, B, Q, R)
    np.testing.assert_array_equal(oks, [True, False])


@pytest.mark.parametrize("kind", SOLVE)
def test_certificate_false_when_no_stabilising_solution(kind):
    """Uncontrollable unstable mode: whatever X comes back, it must not be certified."""
    A, B, Q, R = np.diag([1.5, -0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1)
    X, ok = SOLVE[kind](A, B, Q, R)
    assert not bool(ok)
    assert not bool(CERTIFICATE[kind](X, A, B, Q, R))


@pytest.mark.parametrize("kind", SOLVE)
def test_float32_is_accurate_or_not_certified(kind):
    """Same hard problems in float32: ``ok`` implies within 1e-3 of the float64 solution of
    the same (rounded) data; most problems are certified."""
    certified = total = 0
    for family in FAMILIES:
        for n, m in SHAPES:
            for seed in range(6):
                p32 = [np.asarray(M, np.float32) for M in problem(kind, family, n, m, seed)]
                p64 = [M.astype(np.float64) for M in p32]
                reference = trusted_reference(kind, *p64)
                if reference is None:
                    continue
                X, ok = SOLVE[kind](*p32)
                assert X.dtype == jnp.float32
                total += 1
                if bool(ok):
                    certified += 1
                    err = rel_err(np.asarray(X, np.float64), reference)
                    assert err < 1e-3, (family, n, m, seed, err)
    assert certified >= 0.7 * total, (certified, total)


def test_fallback_path_is_differentiable():
    """Q = 0 with unstable A: the doubling gives X = 0 (not stabilising), the fallback the
    stabilising X; the implicit derivative matches central differences."""
    A, B, R = np.array([[1.5, 1.0], [0.0, 2.0]]), np.array([[0.0], [1.0]]), np.eye(1)
    W = np.array([[1.0, 0.3], [0.3, 2.0]])

    def f(A, s):
        return jnp.sum(are.solve_discrete_are(A, B, s * jnp.eye(2), R) * W)

    X = np.asarray(jax.jit(are.solve_discrete_are)(A, B, np.zeros((2, 2)), R))
    np.testing.assert_allclose(X, scipy.linalg.solve_discrete_are(A, B, 0 * A, R), rtol=1e-10)
    gA, gs = jax.jit(jax.grad(f, argnums=(0, 1)))(A, 0.0)
    f = jax.jit(f)  # the four primal evaluations below: one compilation, not op by op
    h, V = 1e-6, np.array([[0.3, -1.0], [0.5, 0.2]])
    fd = (f(A + h * V, 0.0) - f(A - h * V, 0.0)) / (2 * h)
    assert abs(float(jnp.sum(gA * V)) - float(fd)) < 1e-6 * abs(float(fd))
    fd = (f(A, h) - f(A, -h)) / (2 * h)  # Q = s I, both signs: the solution is smooth in s
    assert abs(float(gs) - float(fd)) < 1e-6 * abs(float(fd))


# ------------------------------------------------------------------ scale-free PBH tests
DOUBLE_INTEGRATOR = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])


def test_pbh_accepts_the_issue_examples():
    A, B = DOUBLE_INTEGRATOR
    D = np.array([[1.0, 0.0]])
    assert are.is_detectable(A, D.T @ (1e8 * np.eye(1)) @ D)  # Weights(Q=1e8, P=1)
    assert are.is_stabilizable(A, 1e9 * B)
    assert are.is_detectable(A, (1e5 * D).T @ (1e5 * D))
    for discrete in (False, True):
        Ad = scipy.linalg.expm(A * 1e-3) if discrete else A
        assert are.is_detectable(Ad, D.T @ (1e8 * D), discrete=discrete, boundary_only=False)
        assert are.is_stabilizable(Ad, 1e9 * B, discrete=discrete)


SCALES = 10.0 ** np.arange(-9, 10, 3)


@pytest.mark.parametrize(("n", "m"), SHAPES)
@pytest.mark.parametrize("seed", range(3))
def test_pbh_scale_invariant(n, m, seed):
    """Random systems with and without genuine rank loss: the answer does not depend on the
    scale of B, Q (both kinds) or A (continuous)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A[0, :], A[:, 0] = 0, 0
    A[0, 0] = 0.5  # an unstable mode (continuous and discrete: exp has |.|>1), x_0 decoupled
    A_d = scipy.linalg.expm(A)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((1, n))
    B_lost, C_lost = B.copy(), C.copy()
    B_lost[0], C_lost[:, 0] = 0, 0  # x_0 neither reachable nor observed
    for discrete, A_ in ((False, A), (True, A_d)):
        for c in SCALES:
            a = c if not discrete else 1.0
            assert are.is_stabilizable(a * A_, c * B, discrete=discrete), c
            assert are.is_detectable(a * A_, c * C.T @ C, discrete=discrete, boundary_only=False)
            assert not are.is_stabilizable(a * A_, c * B_lost, discrete=discrete), c
            Q_lost = c * C_lost.T @ C_lost
            assert not are.is_detectable(a * A_, Q_lost, discrete=discrete, boundary_only=False)


def test_pbh_genuine_failures():
    A = np.diag([1.0, -1.0])
    for c in SCALES:
        assert not are.is_stabilizable(c * A, np.zeros((2, 1)))
        assert not are.is_stabilizable(c * A, c * np.array([[0.0], [1.0]]))
        assert not are.is_detectable(c * np.array([[0.0, 1.0], [0.0, 0.0]]), np.diag([0.0, c]))
        assert not are.is_detectable(c * A, np.diag([0.0, c]), boundary_only=False)
    assert not are.is_stabilizable(np.diag([2.0, 0.5]), np.zeros((2, 1)), discrete=True)
