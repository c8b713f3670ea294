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

Every result is checked under ``jit`` (:func:`care_certificate`, :func:`dare_certificate`:
closed loop stable through a Lyapunov/Stein solve with the Newton Jacobian, small Newton
correction, small relative residual). An uncertified result gets fallbacks: Newton-Kleinman
(CARE) or the Cayley-transformed sign function then Newton-Hewer (DARE). ``return_info=True``
returns ``(X, ok)`` so a caller can flag failure under ``jit``/``vmap`` instead of using a bad X.

The solvers do not raise on bad inputs (they must trace under ``jit``); a caller with concrete
arrays can use :func:`is_stabilizable` and :func:`is_detectable` (eager NumPy, scale-free) to
raise clear errors first.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import ArrayLike

from lqtjax.core.stabilizability import is_detectable, is_stabilizable  # noqa: F401 (re-exported)

Residual = Callable[..., Array]

_MAX_ITERS = 100  # cap on sign / doubling iterations; quadratic, typically 5-20 are used
_NEWTON_STEPS = 2  # polishing steps on F(X) = 0 after the structured iteration
_MAX_NEWTON = 60  # cap on the Newton-Kleinman / Hewer fallback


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
    # literal products, no X = X' shortcuts: jacfwd in X must see this formula.
    # A'XA - X as E'X + XE + E'XE with E = A - I (exact when A is near I): no cancellation
    # for fast-sampled plants (A = I + O(dt)), where A'XA - X is O(dt) of X.
    E = A - jnp.eye(A.shape[-1], dtype=A.dtype)
    gain = jnp.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    return E.T @ X + X @ E + E.T @ X @ E - A.T @ X @ B @ gain + Q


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


# ------------------------------------------------------------------------------ certificate
def _default_tol_for(dtype) -> float:
    """``sqrt(eps)`` of ``dtype``: 1.5e-8 in float64, 3.5e-4 in float32."""
    return float(np.sqrt(np.finfo(dtype).eps))


def _residual_scale(kind: str, X: Array, A: Array, B: Array, Q: Array, R: Array) -> Array:
    """Sum of the Frobenius norms of the terms of ``F(X)``: what ``|F|`` is relative to."""
    nrm = jnp.linalg.norm
    if kind == "continuous":
        return 2 * nrm(A.T @ X) + nrm(X @ B @ jnp.linalg.solve(R, B.T @ X)) + nrm(Q)
    E = A - jnp.eye(A.shape[-1], dtype=A.dtype)  # the terms as dare_residual computes them
    AXB = A.T @ X @ B
    gain_term = AXB @ jnp.linalg.solve(R + B.T @ X @ B, AXB.T)
    return 2 * nrm(E.T @ X) + nrm(E.T @ X @ E) + nrm(gain_term) + nrm(Q)


def _assess(kind: str, X: Array, params: tuple[Array, ...]):
    """Newton correction, closed-loop stability and relative residual of ``X`` in one LU.

    ``J = dF/dX`` at a symmetric ``X`` is the Lyapunov operator ``P -> A_cl'P + P A_cl``
    (continuous) or the Stein operator ``P -> A_cl' P A_cl - P`` (discrete) of the closed loop.
    Solving ``J P = -I`` gives the Lyapunov/Stein solution, positive definite iff ``A_cl`` is
    Hurwitz / Schur (``P >= I`` if Schur; ``P >= I / (2 |A_cl|_2)`` if Hurwitz, tested with
    a factor-2 margin). The same LU gives the Newton correction ``dX = -J^-1 F(X)``, a
    first-order estimate of the forward error of ``X``.

    Returns:
        ``(dX, stable, err, res)``: ``dX`` ``(n, n)``; ``stable`` bool; ``err = |dX| / |X|``;
        ``res = |F(X)| / (sum of the norms of the terms of F)``; all Frobenius.
    """
    residual = care_residual if kind == "continuous" else dare_residual
    A, B, _, R = params
    n = X.shape[-1]
    eye = jnp.eye(n, dtype=X.dtype)
    F = residual(X, *params)
    rhs = -jnp.stack([F.reshape(-1), eye.reshape(-1)], axis=1)
    sol = jnp.linalg.solve(_jacobian(residual, X, params), rhs)
    dX, P = sol[:, 0].reshape(n, n), _sym(sol[:, 1].reshape(n, n))
    if kind == "continuous":
        A_cl = A - B @ jnp.linalg.solve(R, B.T @ X)
        floor = 0.25 / jnp.linalg.norm(A_cl)  # half of 1 / (2 |A_cl|_2) >= 1 / (2 |A_cl|_F)
    else:
        floor = 0.5  # P = sum_k (A_cl')^k A_cl^k >= I
    stable = jnp.all(jnp.isfinite(P)) & (jnp.linalg.eigvalsh(P)[0] >= floor)
    tiny = jnp.finfo(X.dtype).tiny
    err = jnp.linalg.norm(dX) / jnp.maximum(jnp.linalg.norm(X), tiny)
    res = jnp.linalg.norm(F) / jnp.maximum(_residual_scale(kind, X, *params), tiny)
    return dX, stable, err, res


def _is_certified(kind: str, X: Array, params: tuple[Array, ...], tol) -> Array:
    _, stable, err, res = _assess(kind, X, params)
    return jnp.all(jnp.isfinite(X)) & stable & (err <= tol) & (res <= tol)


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


def _sign(Z: Array) -> Array:
    """Matrix sign function of ``Z`` by the determinant-scaled Newton iteration."""
    W, _ = _iterate(_sign_step, lambda Z: Z, Z, _rel_tol(Z.dtype))
    return W


def _sign_step(Z: Array) -> Array:
    """Scaled Newton step ``Z <- (cZ + (cZ)^-1)/2``, ``c = |det Z|^(-1/N)`` for ``Z`` ``(N, N)``."""
    _, logabsdet = jnp.linalg.slogdet(Z)
    c = jnp.exp(-logabsdet / Z.shape[-1])
    return 0.5 * (c * Z + jnp.linalg.inv(Z) / c)


def _stable_subspace(W: Array) -> Array:
    """``X`` with ``range([I; X]) = null(W + I)`` (the stable subspace), by least squares."""
    n = W.shape[-1] // 2
    eye = jnp.eye(n, dtype=W.dtype)
    lhs = jnp.concatenate([W[:n, n:], W[n:, n:] + eye])
    rhs = -jnp.concatenate([W[:n, :n] + eye, W[n:, :n]])
    return _sym(jnp.linalg.lstsq(lhs, rhs)[0])


def _newton_loop(kind: str, X: Array, params: tuple[Array, ...]) -> Array:
    """Newton (Kleinman / Hewer) on ``F(X) = 0`` until the step is below ``sqrt(eps)|X|``.

    From a stabilising ``X`` each iterate is stabilising and the sequence converges to the
    stabilising solution (monotonically from the second iterate), quadratically near it.
    At most ``_MAX_NEWTON`` steps; stops early on a non-finite step.
    """
    tol = _rel_tol(X.dtype)

    def cond(carry):
        k, _, done = carry
        return (k < _MAX_NEWTON) & ~done

    def body(carry):
        k, X, _ = carry
        dX, _, err, _ = _assess(kind, X, params)
        finite = jnp.all(jnp.isfinite(dX))
        X = jnp.where(finite, _sym(X + dX), X)
        return k + 1, X, (err <= tol) | ~finite

    _, X, _ = lax.while_loop(cond, body, (0, X, jnp.asarray(False)))
    return X


def _pick(kind: str, params, tol, first: Array, fallbacks: Callable[[], Array]) -> Array:
    """``first`` if certified, else the result of ``fallbacks()`` (not run when under plain jit)."""
    ok = _is_certified(kind, first, params, tol)
    return lax.cond(ok, lambda: first, fallbacks)


def _newton_fallback(kind: str, candidates: list[Array], params) -> Array:
    """Newton from the stabilising candidate with the smallest Newton correction (the first
    candidate, unchanged, if none has a stable closed loop)."""
    best, best_err, any_stable = candidates[0], jnp.asarray(jnp.inf, params[0].dtype), False
    for X in candidates:
        _, stable, err, _ = _assess(kind, X, params)
        stable = stable & jnp.all(jnp.isfinite(X)) & jnp.isfinite(err)
        take = stable & (err < best_err)
        best = jnp.where(take, X, best)
        best_err = jnp.where(take, err, best_err)
        any_stable = any_stable | stable
    return lax.cond(any_stable, lambda: _newton_loop(kind, best, params), lambda: best)


def _care_primal(A: Array, B: Array, Q: Array, R: Array) -> Array:
    """Stabilising CARE solution from ``sign(H)``, ``H = [[A, -B R^-1 B'], [-Q, -A']]``.

    If the result is not certified (:func:`care_certificate`), Newton-Kleinman iterations from
    it when its closed loop is stable.
    """
    params = (A, B, Q, R)
    H = jnp.block([[A, -B @ jnp.linalg.solve(R, B.T)], [-Q, -A.T]])
    X = _newton_polish(care_residual, _stable_subspace(_sign(H)), params)
    tol = _default_tol_for(A.dtype)
    return _pick("continuous", params, tol, X, lambda: _newton_fallback("continuous", [X], params))


def _sda_step(state: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
    """One doubling step ``(A_k, G_k, H_k) -> (A_{k+1}, G_{k+1}, H_{k+1})``."""
    Ak, Gk, Hk = state
    W = jnp.eye(Ak.shape[-1], dtype=Ak.dtype) + Gk @ Hk
    WinvA = jnp.linalg.solve(W, Ak)
    WinvG = jnp.linalg.solve(W, Gk)
    return Ak @ WinvA, _sym(Gk + Ak @ WinvG @ Ak.T), _sym(Hk + Ak.T @ Hk @ WinvA)


def _sda(A: Array, G: Array, Q: Array) -> Array:
    """``H_k`` of the SDA from ``(A, G, Q)``, stopped when ``|A_k|_F <= sqrt(eps)``.

    ``H_k - X = O(|A_k|^2)``: the stop is on ``A_k`` (which goes to zero like
    ``rho(A_cl)^(2^k)``), not on the change of ``H_k``, which stalls for many steps when the
    closed loop has a pole near 1 (slow plants sampled fast). Stops on the last finite state if
    ``A_k`` overflows (no stabilising doubling limit, e.g. ``Q = 0`` with unstable ``A``).
    """
    tol = _rel_tol(A.dtype)

    def cond(carry):
        k, _, done = carry
        return (k < _MAX_ITERS) & ~done

    def body(carry):
        k, old, _ = carry
        new = _sda_step(old)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(M)) for M in new]))
        new = jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, old)
        return k + 1, new, (jnp.linalg.norm(new[0]) <= tol) | ~finite

    _, (_, _, X), _ = lax.while_loop(cond, body, (0, (A, G, Q), jnp.asarray(False)))
    return X


def _dare_cayley_sign(A: Array, G: Array, Q: Array) -> Array:
    """Stable deflating subspace of the symplectic pencil ``L - λM`` by the sign function of its
    Cayley transform ``(L + M)^-1 (L - M)`` (eigenvalues ``(λ-1)/(λ+1)``: inside the unit
    circle -> left half plane), ``L = [[A, 0], [-Q, I]]``, ``M = [[I, G], [0, A']]``.

    Needs ``L + M`` invertible (no pencil eigenvalue at ``-1``, true when the stabilising
    solution exists) but not ``A``; handles poles near ``1`` (fast sampling) like the CARE.
    """
    n = A.shape[-1]
    eye, zero = jnp.eye(n, dtype=A.dtype), jnp.zeros_like(A)
    L = jnp.block([[A, zero], [-Q, eye]])
    M = jnp.block([[eye, G], [zero, A.T]])
    return _stable_subspace(_sign(jnp.linalg.solve(L + M, L - M)))


def _dare_primal(A: Array, B: Array, Q: Array, R: Array) -> Array:
    """Stabilising DARE solution: SDA from ``(A, B R^-1 B', Q)`` and 2 Newton steps; if that is
    not certified (:func:`dare_certificate`), the Cayley-transformed sign function, then
    Newton-Hewer iterations from the better stabilising candidate.
    """
    params = (A, B, Q, R)
    G = _sym(B @ jnp.linalg.solve(R, B.T))
    X = _newton_polish(dare_residual, _sda(A, G, Q), params)
    tol = _default_tol_for(A.dtype)

    def fallbacks():
        Y = _newton_polish(dare_residual, _dare_cayley_sign(A, G, Q), params)
        fallback = lambda: _newton_fallback("discrete", [X, Y], params)  # noqa: E731
        return _pick("discrete", params, tol, Y, fallback)

    return _pick("discrete", params, tol, X, fallbacks)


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


def solve_continuous_are(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, *, return_info: bool = False
) -> Array | tuple[Array, Array]:
    """Stabilising solution of ``A'X + XA - X B R^-1 B' X + Q = 0`` (sign function + Newton).

    Assumes, without checking (see :func:`is_stabilizable`, :func:`is_detectable`): ``Q`` PSD and
    ``R`` PD (only their symmetric parts are used), ``(A, B)`` stabilisable, and no unobservable
    mode of ``(Q, A)`` on the imaginary axis, i.e. no Hamiltonian eigenvalue on the imaginary
    axis. Then ``A - B R^-1 B' X`` is Hurwitz. If the assumptions fail, or the problem is too
    ill-conditioned for the dtype, ``X`` is meaningless (large or NaN): pass
    ``return_info=True`` (or call :func:`care_certificate`) to know, under ``jit``. A result
    that is not certified after the sign function gets Newton-Kleinman iterations from it (when
    its closed loop is stable). Differentiable in all arguments (implicit function theorem).

    Args:
        A: ``(n, n)`` state matrix.
        B: ``(n, m)`` input matrix.
        Q: ``(n, n)`` state weight.
        R: ``(m, m)`` input weight (the paper's ``P``).
        return_info: also return ``ok = care_certificate(X, A, B, Q, R)``.

    Returns:
        ``X``, ``(n, n)`` symmetric PSD, in the common floating dtype of the inputs; with
        ``return_info``, ``(X, ok)``, ``ok`` a bool ``()`` array.
    """
    params = _prepare(A, B, Q, R)
    X = _care(*params)
    if not return_info:
        return X
    return X, _is_certified("continuous", lax.stop_gradient(X), params, _tol_of(None, X))


def solve_discrete_are(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, *, return_info: bool = False
) -> Array | tuple[Array, Array]:
    """Stabilising solution of ``A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q = 0`` (SDA + Newton).

    Assumes, without checking (see :func:`is_stabilizable`, :func:`is_detectable` with
    ``discrete=True``): ``Q`` PSD and ``R`` PD (only their symmetric parts are used),
    ``(A, B)`` stabilisable and no unobservable mode of ``(Q, A)`` on the unit circle. Then
    ``A - B (R + B'XB)^-1 B'XA`` is Schur stable. The doubling (the Riccati recursion from
    ``X = 0`` over ``2^k`` steps) is tried first; if its result is not certified (e.g. an
    undetectable unstable mode, where it tends to the minimal, non-stabilising solution, or a
    closed-loop pole too close to 1), the sign function of the Cayley-transformed symplectic
    pencil, then Newton-Hewer iterations from the better stabilising candidate. If the
    assumptions fail, or the problem is too ill-conditioned for the dtype, ``X`` is meaningless:
    pass ``return_info=True`` (or call :func:`dare_certificate`) to know, under ``jit``.
    Differentiable in all arguments (implicit function theorem).

    Args:
        A: ``(n, n)`` state matrix.
        B: ``(n, m)`` input matrix.
        Q: ``(n, n)`` state weight.
        R: ``(m, m)`` input weight.
        return_info: also return ``ok = dare_certificate(X, A, B, Q, R)``.

    Returns:
        ``X``, ``(n, n)`` symmetric PSD, in the common floating dtype of the inputs; with
        ``return_info``, ``(X, ok)``, ``ok`` a bool ``()`` array.
    """
    params = _prepare(A, B, Q, R)
    X = _dare(*params)
    if not return_info:
        return X
    return X, _is_certified("discrete", lax.stop_gradient(X), params, _tol_of(None, X))


_CERT_DOC = """Whether ``X`` is certified as the stabilising solution of the {long}: a jnp bool.

    Pure JAX (``jit``, ``vmap``, GPU; no eigenvalue routines but ``eigvalsh``), not
    differentiable (a bool); ``X`` is not differentiated through. ``ok`` is ``True`` iff all of

    - ``X`` is finite;
    - the closed loop ``{closed}`` is {stable}, certified by ``J P = -I`` having a positive
      definite solution ``P`` (Lyapunov/Stein), where ``J = dF/dX`` is the Jacobian used for
      Newton and the derivatives (so a ``True`` also means ``J`` is invertible and the
      implicit derivatives exist);
    - the Newton correction is small, ``|J^-1 F(X)|_F <= tol |X|_F``: the linearised forward
      error of ``X`` (it accounts for the conditioning, unlike the residual alone);
    - the relative residual is small, ``|F(X)|_F <= tol * (sum of the Frobenius norms of the
      terms of F)``, with ``F`` = :func:`{residual}`.

    ``False`` means ``X`` must not be used (not a solution, not stabilising, NaN, or too
    ill-conditioned to be trusted in this dtype).

    Args:
        X: ``(n, n)`` candidate solution.
        A: ``(n, n)``. B: ``(n, m)``. Q: ``(n, n)`` (symmetric part used). R: ``(m, m)``.
        tol: relative tolerance; default ``sqrt(eps)`` of the dtype (1.5e-8 for float64,
            3.5e-4 for float32).

    Returns:
        ``ok``, bool array of shape ``()`` (batch with ``vmap``).
    """


def care_certificate(
    X: ArrayLike, A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, *, tol=None
) -> Array:
    A, B, Q, R = _prepare(A, B, Q, R)
    X = _sym(lax.stop_gradient(jnp.asarray(X, A.dtype)))
    return _is_certified("continuous", X, (A, B, Q, R), _tol_of(tol, X))


def dare_certificate(
    X: ArrayLike, A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, *, tol=None
) -> Array:
    A, B, Q, R = _prepare(A, B, Q, R)
    X = _sym(lax.stop_gradient(jnp.asarray(X, A.dtype)))
    return _is_certified("discrete", X, (A, B, Q, R), _tol_of(tol, X))


care_certificate.__doc__ = _CERT_DOC.format(
    long="CARE ``A'X + XA - X B R^-1 B' X + Q = 0``",
    closed="A - B R^-1 B' X",
    stable="Hurwitz",
    residual="care_residual",
)
dare_certificate.__doc__ = _CERT_DOC.format(
    long="DARE ``A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q = 0``",
    closed="A - B (R + B'XB)^-1 B'XA",
    stable="Schur stable (spectral radius < 1)",
    residual="dare_residual",
)


def _tol_of(tol, X: Array):
    return _default_tol_for(X.dtype) if tol is None else tol


