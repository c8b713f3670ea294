"""Eager stabilisability and detectability checks (NumPy, on concrete matrices): PBH tests.

:func:`is_stabilizable` and :func:`is_detectable` decide, on the host, whether the algebraic
Riccati equations of :mod:`lqtjax.core.are` have a stabilising solution; the input checks of
:mod:`lqtjax.core.validation` call them once per (plant, weights).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from jax.typing import ArrayLike


# ------------------------------------------------------------- eager checks (NumPy, concrete)
def _balance(A: np.ndarray) -> np.ndarray:
    """Diagonal ``d`` (powers of 2) such that ``diag(d)^-1 A diag(d)`` has rows and columns of
    similar norms (Parlett-Reinsch); the eigenvalues are unchanged and the scaling exact."""
    A, d = A.copy(), np.ones(A.shape[0])
    for _ in range(100):
        changed = False
        for i in range(A.shape[0]):
            c = np.linalg.norm(np.delete(A[:, i], i))
            r = np.linalg.norm(np.delete(A[i, :], i))
            if c == 0 or r == 0:
                continue
            f = 2.0 ** np.round(0.5 * np.log2(r / c))
            if f != 1:
                A[:, i] *= f
                A[i, :] /= f
                d[i] *= f
                changed = True
        if not changed:
            break
    return d


def _basis(M: np.ndarray) -> np.ndarray:
    """Orthonormal basis ``(k, N)`` (rows) of the row space of ``M`` ``(., N)`` (numerical rank:
    singular values above ``max(shape) eps`` of the largest)."""
    if M.size == 0:
        return np.zeros((0, M.shape[1]))
    _, s, Vt = np.linalg.svd(M, full_matrices=False)
    keep = s > max(M.shape) * np.finfo(float).eps * s[0] if s[0] > 0 else np.zeros(s.shape, bool)
    return Vt[keep]


def _normalised(A: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Balancing ``d``, balanced ``A / a`` and the scale ``a = |A_bal|_2`` (1 if ``A = 0``)."""
    d = _balance(A)
    Ab = A * d[None, :] / d[:, None]
    a = float(np.linalg.norm(Ab, 2)) or 1.0
    return d, Ab / a, a


def _modes(A: np.ndarray, scale: float, discrete: bool, tol: float, boundary_only: bool):
    """Eigenvalues of ``A`` that are not strictly stable (or only those on the boundary), within
    ``tol`` relative to ``|A|`` (continuous: scale-free) or to ``max(1, |A|)`` (discrete)."""
    lam = np.linalg.eigvals(A)
    margin = np.abs(lam) - 1.0 if discrete else lam.real
    slack = tol * (max(1.0, scale) if discrete else scale)
    return lam[np.abs(margin) <= slack] if boundary_only else lam[margin >= -slack]


def _pbh(S: np.ndarray, modes: np.ndarray, pencil: Callable, tol: float) -> bool:
    """PBH test: ``pencil(S - μI)`` has rank ``n`` (relative to its norm) for every ``μ``."""
    n = S.shape[0]
    for mu in modes:
        s = np.linalg.svd(pencil(S - mu * np.eye(n)), compute_uv=False)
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

    Scale-free: ``A`` is balanced (exact diagonal similarity ``T``) and divided by its norm, and
    ``B`` (as ``T^-1 B``) replaced by an orthonormal basis of its range, before the rank test.
    So multiplying ``B`` (or, in continuous time, ``A``) by any positive factor, or rescaling
    the states by powers of 2, does not change the answer; only genuine rank loss does.

    Args:
        A: ``(n, n)``.
        B: ``(n, m)``.
        discrete: unit circle instead of the imaginary axis.
        tol: relative tolerance, for both which eigenvalues count as not stable (scaled by
            ``|A|``, discrete: ``max(1, |A|)``) and the rank of the normalised
            ``[A - λI, B]``. Default ``sqrt(eps)`` of float64.

    Returns:
        ``bool``.
    """
    A, B, tol = np.asarray(A, float), np.asarray(B, float), _default_tol(tol)
    d, S, a = _normalised(A)
    U = _basis((B / d[:, None]).T).T  # (n, rank B)
    modes = _modes(A, a, discrete, tol, boundary_only=False)
    return _pbh(S, modes / a, lambda M: np.hstack([M, U]), tol)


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
    stabilising ARE solution to exist (enough for :func:`solve_continuous_are` and
    :func:`solve_discrete_are`). ``boundary_only=False`` tests textbook detectability (all
    ``Re λ >= 0``, resp. ``|λ| >= 1``). Eager NumPy; concrete inputs.

    Scale-free as :func:`is_stabilizable`: ``Q`` (as ``Q T``) is replaced by an orthonormal
    basis of its row space, so any positive factor on ``Q`` (or on ``C``) cancels.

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
    d, S, a = _normalised(A)
    V = _basis(Q * d[None, :])  # (rank Q, n)
    modes = _modes(A, a, discrete, tol, boundary_only=boundary_only)
    return _pbh(S, modes / a, lambda M: np.vstack([M, V]), tol)
