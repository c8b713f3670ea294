"""Algebraic Riccati equations: the ``t_f -> inf`` limit of the Riccati pass (eq. (15)).

Pure-JAX solvers for the continuous (CARE) and discrete (DARE) algebraic Riccati equations,
safe under ``jit`` and ``vmap``, and differentiable (forward and reverse mode) through the
implicit function theorem rather than through the iterations.

- CARE: matrix sign function of the Hamiltonian (scaled Newton iteration), then the stable
  invariant subspace by least squares.
- DARE: structure-preserving doubling algorithm (SDA).

Both are finished with Newton steps on the residual ``F(X) = 0``, whose Jacobian (by
``jax.jacfwd``, ``(n*n, n*n)``) is also the one used for the derivatives. That is cheap for the
sizes of this library (``n`` up to ~20): ``O(n^4)`` memory and ``O(n^6)`` work per solve.

The solvers do not check their inputs (they must trace under ``jit``); a caller with concrete
arrays can use :func:`is_stabilizable` and :func:`is_detectable` (eager NumPy) to raise clear
errors first.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import ArrayLike

Residual = Callable[..., Array]

_MAX_ITERS = 100  # cap on sign / doubling iterations; quadratic, typically 5-20 are used
_NEWTON_STEPS = 2  # polishing steps on F(X) = 0 after the structured iteration


def _sym(X: Array) -> Array:
    return 0.5 * (X + X.T)


def _rel_tol(dtype) -> float:
    """Stop when the relative change is below sqrt(eps): the next iterate is then at ~eps."""
    return float(np.sqrt(np.finfo(dtype).eps))


# ----------------------------------------------------------------------------- residuals
def care_residual(X: Array, A: Array, B: Array, Q: Array, R: Array) -> Array:
    """``F(X) = A'X + XA - X B R^-1 B' X + Q``: eq. (15) at steady state.

    The paper's ``R``, ``P`` and ``D'QD`` are ``X``, ``R`` and ``Q`` here.

    Args:
        X: ``(n, n)``. A: ``(n, n)``. B: ``(n, m)``. Q: ``(n, n)``. R: ``(m, m)``.

    Returns:
        ``(n, n)`` residual (zero at a solution).
    """
    return A.T @ X + X @ A - X @ B @ jnp.linalg.solve(R, B.T @ X) + Q


def dare_residual(X: Array, A: Array, B: Array, Q: Array, R: Array) -> Array:
    """``F(X) = A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q``.

    Args:
        X: ``(n, n)``. A: ``(n, n)``. B: ``(n, m)``. Q: ``(n, n)``. R: ``(m, m)``.

    Returns:
        ``(n, n)`` residual (zero at a solution).
    """
    # literal products, no X = X' shortcuts: jacfwd in X must see this formula
    gain = jnp.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    return A.T @ X @ A - X - A.T @ X @ B @ gain + Q


# ------------------------------------------------------------- Newton and implicit derivative
def _jacobian(residual: Residual, X: Array, params: tuple[Array, ...]) -> Array:
    """``dvec(F)/dvec(X)`` at ``X``, ``(n*n, n*n)``, rows for ``F``, columns for ``X`` (C order)."""
    n = X.shape[-1]
    return jax.jacfwd(residual)(X, *params).reshape(n * n, n * n)


def _newton_polish(residual: Residual, X: Array, params: tuple[Array, ...]) -> Array:
    """``_NEWTON_STEPS`` Newton steps ``X <- X - J^-1 F(X)`` on ``F(X) = 0``, symmetrising each."""

    def step(_, X):
        dX = jnp.linalg.solve(_jacobian(residual, X, params), -residual(X, *params).reshape(-1))
        return _sym(X + dX.reshape(X.shape))

    return lax.fori_loop(0, _NEWTON_STEPS, step, X)


def _implicit(primal: Callable[..., Array], residual: Residual) -> Callable[..., Array]:
    """Wrap ``primal(A, B, Q, R) -> X`` with the implicit-function-theorem JVP of ``F(X, p) = 0``.

    ``dX = -J^-1 (dF/dp . dp)`` with ``J = dF/dX``; ``jnp.linalg.solve`` transposes, so reverse
    mode works too. The iterations of ``primal`` are never differentiated.
    """

    @jax.custom_jvp
    def solve(A, B, Q, R):
        return primal(A, B, Q, R)

    @solve.defjvp
    def solve_jvp(primals, tangents):
        X = solve(*primals)
        _, dF = jax.jvp(lambda *p: residual(X, *p), primals, tangents)
        dX = jnp.linalg.solve(_jacobian(residual, X, primals), -dF.reshape(-1))
        return X, dX.reshape(X.shape)

    return solve


# ------------------------------------------------------------------------ primal iterations
def _iterate(step: Callable, measured: Callable, state, tol: float):
    """Run ``state <- step(state)`` until ``|Δm| <= tol |m|`` (``m = measured(state)``) or the cap.

    Returns:
        ``(state, iterations)``.
    """

    def cond(carry):
        k, _, done = carry
        return (k < _MAX_ITERS) & ~done

    def body(carry):
        k, old, _ = carry
        new = step(old)
        change = jnp.linalg.norm(measured(new) - measured(old))
        return k + 1, new, change <= tol * jnp.linalg.norm(measured(new))

    k, state, _ = lax.while_loop(cond, body, (0, state, jnp.asarray(False)))
    return state, k


def _sign_step(Z: Array) -> Array:
    """Scaled Newton step ``Z <- (cZ + (cZ)^-1)/2``, ``c = |det Z|^(-1/N)`` for ``Z`` ``(N, N)``."""
    _, logabsdet = jnp.linalg.slogdet(Z)
    c = jnp.exp(-logabsdet / Z.shape[-1])
    return 0.5 * (c * Z + jnp.linalg.inv(Z) / c)


def _care_primal(A: Array, B: Array, Q: Array, R: Array) -> Array:
    """Stabilising CARE solution from ``sign(H)``, ``H = [[A, -B R^-1 B'], [-Q, -A']]``."""
    n = A.shape[-1]
    H = jnp.block([[A, -B @ jnp.linalg.solve(R, B.T)], [-Q, -A.T]])
    W, _ = _iterate(_sign_step, lambda Z: Z, H, _rel_tol(A.dtype))
    eye = jnp.eye(n, dtype=A.dtype)
    # range([I; X]) = null(W + I): (W + I) [I; X] = 0
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + eye])
    rhs = -jnp.concatenate([W[:n, :n] + eye, W[n:, :n]])
    X = jnp.linalg.lstsq(lhs, rhs)[0]
    return _newton_polish(care_residual, _sym(X), (A, B, Q, R))


def _sda_step(state: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
    """One doubling step ``(A_k, G_k, H_k) -> (A_{k+1}, G_{k+1}, H_{k+1})``."""
    Ak, Gk, Hk = state
    W = jnp.eye(Ak.shape[-1], dtype=Ak.dtype) + Gk @ Hk
    WinvA = jnp.linalg.solve(W, Ak)
    WinvG = jnp.linalg.solve(W, Gk)
    return Ak @ WinvA, _sym(Gk + Ak @ WinvG @ Ak.T), _sym(Hk + Ak.T @ Hk @ WinvA)


def _dare_primal(A: Array, B: Array, Q: Array, R: Array) -> Array:
    """Stabilising DARE solution ``X = lim H_k`` of the SDA from ``(A, B R^-1 B', Q)``."""
    G = _sym(B @ jnp.linalg.solve(R, B.T))
    (_, _, X), _ = _iterate(_sda_step, lambda s: s[2], (A, G, Q), _rel_tol(A.dtype))
    return _newton_polish(dare_residual, X, (A, B, Q, R))


_care = _implicit(_care_primal, care_residual)
_dare = _implicit(_dare_primal, dare_residual)


# ------------------------------------------------------------------------------ public API
def _prepare(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> tuple[Array, ...]:
    """Common floating dtype (float32 stays float32), symmetric parts of ``Q`` and ``R``.

    Symmetrising here, outside the custom JVP, makes primal and derivative agree for any
    tangent of ``Q`` and ``R`` and makes their gradients symmetric. Shape errors at trace time.
    """
    dtype = jnp.result_type(A, B, Q, R, 1.0)
    A, B, Q, R = (jnp.asarray(M, dtype) for M in (A, B, Q, R))
    n, m = B.shape if B.ndim == 2 else (-1, -1)
    expected = {"A": (n, n), "B": (n, m), "Q": (n, n), "R": (m, m)}
    for name, M in zip("ABQR", (A, B, Q, R), strict=True):
        if M.shape != expected[name]:
            raise ValueError(
                f"{name} must have shape {expected[name]} (B is {B.shape}), got {M.shape}"
            )
    return A, B, _sym(Q), _sym(R)


def solve_continuous_are(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> Array:
    """Stabilising solution of ``A'X + XA - X B R^-1 B' X + Q = 0`` (sign function + Newton).

    Assumes, without checking (see :func:`is_stabilizable`, :func:`is_detectable`): ``Q`` PSD and
    ``R`` PD (only their symmetric parts are used), ``(A, B)`` stabilisable, and no unobservable
    mode of ``(Q, A)`` on the imaginary axis, i.e. no Hamiltonian eigenvalue on the imaginary
    axis. Then ``A - B R^-1 B' X`` is Hurwitz. If the assumptions fail the result is silently
    meaningless (large or NaN). Differentiable in all arguments (implicit function theorem).

    Args:
        A: ``(n, n)`` state matrix.
        B: ``(n, m)`` input matrix.
        Q: ``(n, n)`` state weight.
        R: ``(m, m)`` input weight (the paper's ``P``).

    Returns:
        ``X``, ``(n, n)`` symmetric PSD, in the common floating dtype of the inputs.
    """
    return _care(*_prepare(A, B, Q, R))


def solve_discrete_are(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> Array:
    """Stabilising solution of ``A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q = 0`` (SDA + Newton).

    Assumes, without checking (see :func:`is_stabilizable`, :func:`is_detectable` with
    ``discrete=True, boundary_only=False``): ``Q`` PSD and ``R`` PD (only their symmetric parts
    are used), ``(A, B)`` stabilisable and ``(Q, A)`` detectable. Then ``A - B (R + B'XB)^-1 B'XA``
    is Schur stable. Detectability is more than existence needs (no unobservable mode on the unit
    circle), but the doubling is the Riccati recursion from ``X = 0`` over ``2^k`` steps: without
    it, it converges to the minimal PSD solution, which is not stabilising (``Q = 0`` with
    unstable ``A`` gives ``X = 0``). If the assumptions fail the result is silently meaningless.
    Differentiable in all arguments (implicit function theorem).

    Args:
        A: ``(n, n)`` state matrix.
        B: ``(n, m)`` input matrix.
        Q: ``(n, n)`` state weight.
        R: ``(m, m)`` input weight.

    Returns:
        ``X``, ``(n, n)`` symmetric PSD, in the common floating dtype of the inputs.
    """
    return _dare(*_prepare(A, B, Q, R))


# ------------------------------------------------------------- eager checks (NumPy, concrete)
def _modes(A: np.ndarray, discrete: bool, tol: float, boundary_only: bool) -> np.ndarray:
    """Eigenvalues of ``A`` that are not strictly stable (or only those on the boundary)."""
    lam = np.linalg.eigvals(A)
    margin = np.abs(lam) - 1.0 if discrete else lam.real
    slack = tol * max(1.0, np.linalg.norm(A, 2))
    return lam[np.abs(margin) <= slack] if boundary_only else lam[margin >= -slack]


def _pbh(A: np.ndarray, modes: np.ndarray, pencil: Callable, tol: float) -> bool:
    """PBH test: ``pencil(A - λI)`` has rank ``n`` (relative to its norm) for every ``λ``."""
    n = A.shape[0]
    for lam in modes:
        s = np.linalg.svd(pencil(A - lam * np.eye(n)), compute_uv=False)
        if s[n - 1] <= tol * max(1.0, s[0]):
            return False
    return True


def _default_tol(tol: float | None) -> float:
    return float(np.sqrt(np.finfo(np.float64).eps)) if tol is None else tol


def is_stabilizable(
    A: ArrayLike, B: ArrayLike, *, discrete: bool = False, tol: float | None = None
) -> bool:
    """Whether ``(A, B)`` is stabilisable: ``rank [A - λI, B] = n`` for every eigenvalue ``λ``
    of ``A`` with ``Re λ >= 0`` (``|λ| >= 1`` if ``discrete``). Eager NumPy; concrete inputs.

    Args:
        A: ``(n, n)``.
        B: ``(n, m)``.
        discrete: unit circle instead of the imaginary axis.
        tol: relative tolerance, for both which eigenvalues count as not stable (scaled by
            ``max(1, ||A||)``) and the rank (scaled by the largest singular value).
            Default ``sqrt(eps)`` of float64.

    Returns:
        ``bool``.
    """
    A, B, tol = np.asarray(A, float), np.asarray(B, float), _default_tol(tol)
    modes = _modes(A, discrete, tol, boundary_only=False)
    return _pbh(A, modes, lambda S: np.hstack([S, B]), tol)


def is_detectable(
    A: ArrayLike,
    Q: ArrayLike,
    *,
    discrete: bool = False,
    tol: float | None = None,
    boundary_only: bool = True,
) -> bool:
    """Whether ``(Q, A)`` has no unobservable mode on the imaginary axis (unit circle if
    ``discrete``): ``rank [A - λI; Q] = n`` for those eigenvalues ``λ`` of ``A``.

    With ``(A, B)`` stabilisable, ``Q`` PSD and ``R`` PD this is exactly the condition for the
    stabilising ARE solution to exist (enough for :func:`solve_continuous_are`).
    ``boundary_only=False`` tests textbook detectability (all ``Re λ >= 0``, resp. ``|λ| >= 1``),
    which :func:`solve_discrete_are` needs. Eager NumPy; concrete inputs.

    Args:
        A: ``(n, n)``.
        Q: ``(n, n)`` PSD state weight (``Q`` or any ``C`` with ``Q = C'C``, ``(p, n)``).
        discrete: unit circle instead of the imaginary axis.
        tol: relative tolerance as in :func:`is_stabilizable`.
        boundary_only: test only marginal modes (default) or all non-stable modes.

    Returns:
        ``bool``.
    """
    A, Q, tol = np.asarray(A, float), np.asarray(Q, float), _default_tol(tol)
    modes = _modes(A, discrete, tol, boundary_only=boundary_only)
    return _pbh(A, modes, lambda S: np.vstack([S, Q]), tol)
