"""Input checks for :func:`lqtjax.solve`.

Type, dtype and shape checks run at trace time (they also fire under a user's ``jit``: dtype and
shape are static). Value checks of the small matrices (symmetric, definite, stabilisable, dt
within the continuous scheme's conditioning bound) run on the host, only on concrete arrays.
The checks of the large arrays (finite reference and x0) and of the results (finite, ARE
certified) run on the device inside the solve and come back as ``Solution.status``: under a
user's ``jit``/``vmap``/``grad`` nothing can raise, read ``sol.status`` or call ``lqt.check``.

Dtypes: float32 and float64 arrays, integer arrays (promoted to the default float), Python
numbers, lists and tuples are accepted. Bool, string, object and other non-numeric arrays are a
``TypeError``, and so are half-precision floats (float16, bfloat16, float8): the Riccati equation
needs float32 or float64, so they are rejected with the remedy ``.astype(np.float32)`` rather
than upcast silently. Complex inputs are a ``TypeError`` too.

Definiteness (:func:`weight_diagnostics`) is judged per entry, so that weights may be scaled
freely and may span many orders of magnitude: a symmetric ``M`` is positive semidefinite when
its diagonal is nonnegative and its diagonally scaled form ``C = D^-1/2 M D^-1/2``
(``D = diag(M)``) has no eigenvalue below ``-PSD_TOL k eps``; positive definite when its
diagonal is positive and ``C``'s smallest eigenvalue exceeds ``PD_TOL k eps``; ``eps`` is that of
the input's dtype and ``k`` the size of ``M``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lqtjax.core import are
from lqtjax.core.dtypes import check_dtype, result_dtype  # noqa: F401 (re-exported)
from lqtjax.core.schemes import CONTINUOUS_RHO_DT_MAX, CONTINUOUS_RHO_DT_RTOL
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights

METHODS = ("continuous", "discrete")
HORIZONS = ("finite", "infinite", "infinite_paper")
# Tolerances of weight_diagnostics, in units of k * eps (k: matrix size, eps: the input dtype's).
# Rounding in a Gram-type weight T' diag(q) T perturbs each entry of C = D^-1/2 M D^-1/2 by at
# most ~k eps (Cauchy-Schwarz) and eigvalsh adds ~eps ||C||; over random T, q spanning 1e12 and
# scales 1e-12..1e12 the worst seen was asymmetry 0.5 k eps and lambda_min(C) = -1.3 k eps for a
# rank-deficient (PSD) M. Symmetric and PSD allow 8 k eps; PD needs lambda_min(C) > 2 k eps
# (above the rounding level, so that the sign is certain, without rejecting float32 P of scaled
# condition number up to ~1 / (2 k eps)). A relative negative eigenvalue of 1e-5 is caught in
# float32, of ~1e-14 in float64.
PSD_TOL = 8.0
PD_TOL = 2.0


def concrete(x) -> np.ndarray | None:
    """``x`` as a NumPy array when it is concrete, ``None`` when it is a tracer."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def check_options(method, horizon, dt) -> float:
    """Check ``method``, ``horizon`` and ``dt``; return ``dt`` as a Python float."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if horizon not in HORIZONS:
        raise ValueError(f"horizon must be one of {HORIZONS}, got {horizon!r}")
    if isinstance(dt, jax.core.Tracer):
        raise TypeError(
            "dt must be a concrete Python float (it is a static argument of lqtjax.solve); "
            "got a traced value — keep dt outside jit/vmap/grad"
        )
    real = isinstance(dt, int | float | np.integer | np.floating) or (
        isinstance(dt, np.ndarray | jax.Array) and np.ndim(dt) == 0
        and np.issubdtype(np.asarray(dt).dtype, np.number)
        and not np.issubdtype(np.asarray(dt).dtype, np.complexfloating))
    if not real or isinstance(dt, bool | np.bool_):
        raise TypeError(f"dt must be a positive finite float, got {dt!r} ({type(dt).__name__})")
    dt_f = float(dt)
    if not math.isfinite(dt_f) or dt_f <= 0.0:
        raise ValueError(f"dt must be a positive finite float, got {dt!r}")
    return dt_f


def check_inputs(system, weights, reference, x0=None) -> None:
    """Trace-time checks of the argument types and dtypes of :func:`lqtjax.solve`.

    Meant to run first, before anything is converted with ``jnp.asarray`` (which would otherwise
    fail inside JAX on a string or object ``reference``).

    Raises:
        TypeError: ``system`` not a ``LinearSystem``, ``weights`` not a ``Weights``, or any
            array of a non-numeric, bool, complex or half-precision dtype.
    """
    if not isinstance(system, LinearSystem):
        raise TypeError(f"system must be an lqtjax.LinearSystem, got {type(system).__name__}")
    if not isinstance(weights, Weights):
        raise TypeError(f"weights must be an lqtjax.Weights, got {type(weights).__name__}; "
                        "build one with lqtjax.Weights(Q, P, S)")
    for name, a in zip(("system.A", "system.B", "system.D"), system, strict=True):
        check_dtype(name, a)
    for name, a in zip(("weights.Q", "weights.P", "weights.S"), weights, strict=True):
        check_dtype(name, a)
    check_dtype("reference", reference)
    check_dtype("x0", x0)


def check_system(system) -> None:
    """Type, dtype and shape checks of ``A (n, n)``, ``B (n, m)``, ``D (p, n)``; n, m, p >= 1."""
    if not isinstance(system, LinearSystem):
        raise TypeError(f"system must be an lqtjax.LinearSystem, got {type(system).__name__}")
    for name, a in zip(("system.A", "system.B", "system.D"), system, strict=True):
        check_dtype(name, a)
    A, B, D = (jnp.shape(a) for a in system)
    if len(A) != 2 or A[0] != A[1]:
        raise ValueError(f"system.A must be square (n, n), got shape {A}")
    n = A[0]
    if n == 0:
        raise ValueError("system.A is 0x0: the plant needs at least one state (n >= 1)")
    if len(B) != 2 or B[0] != n:
        raise ValueError(f"system.B must have shape ({n}, m) since A is {n}x{n}, got shape {B}")
    if B[1] == 0:
        raise ValueError(f"system.B has 0 columns (shape {B}): the plant needs at least one "
                         "input (m >= 1) to be controlled")
    if len(D) != 2 or D[1] != n:
        raise ValueError(f"system.D must have shape (p, {n}) since A is {n}x{n}, got shape {D}")
    if D[0] == 0:
        raise ValueError(f"system.D has 0 rows (shape {D}): the plant needs at least one output "
                         "(p >= 1) to track; to regulate the whole state use D = I")


def check_reference(shape: tuple, n_outputs: int, D_shape: tuple) -> tuple[tuple, int]:
    """Check ``reference (..., N+1, p)``; return ``(batch_shape, N)``."""
    if len(shape) < 2 or shape[-1] != n_outputs:
        raise ValueError(
            f"reference must have shape (..., N+1, {n_outputs}), got {shape}: the system has "
            f"{n_outputs} outputs (D is {D_shape[0]}x{D_shape[1]})"
        )
    if shape[-2] < 2:
        raise ValueError(
            f"reference must have at least 2 samples along its time axis (-2), got shape {shape}"
        )
    return tuple(shape[:-2]), shape[-2] - 1


def check_x0(shape: tuple, batch_shape: tuple, n_states: int) -> None:
    """Check that ``x0`` broadcasts to ``batch_shape + (n,)``."""
    target = (*batch_shape, n_states)
    if shape == target or shape == (n_states,):  # the usual cases, without broadcast_shapes
        return
    try:
        ok = shape[-1:] == (n_states,) and np.broadcast_shapes(shape, target) == target
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(
            f"x0 must have shape ({n_states},) or broadcast to {target} (batch shape of the "
            f"reference + n states), got shape {shape}"
        )


def _check_finite(name: str, value) -> None:
    v = concrete(value)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains NaN or inf")


class WeightDiagnostics(NamedTuple):
    """What :func:`weight_diagnostics` finds; scalars (or batch arrays) of the ``xp`` used.

    Attributes:
        ok: bool, the matrix passes; equivalently ``margin > 0`` (definite) or ``margin >= 0``.
        margin: float, ``lam - tolerance`` (definite) or ``lam + tolerance`` (semidefinite);
            ``-inf`` when a structural condition fails (non-finite, asymmetric, bad diagonal).
        min_eigenvalue: ``lam``, the smallest eigenvalue of ``C = D^-1/2 sym(M) D^-1/2``.
        min_diagonal: the smallest diagonal entry of ``M``.
        asymmetry: ``max |M_ij - M_ji| / sqrt(d_i d_j)`` (``d_i = max(|M_ii|, tiny)``).
        tolerance: the eigenvalue tolerance, ``PD_TOL k eps`` or ``PSD_TOL k eps`` (a float).
        sym_tolerance: the asymmetry tolerance, ``PSD_TOL k eps`` (a float).
        finite: bool, every entry of ``M`` is finite.
    """

    ok: Any
    margin: Any
    min_eigenvalue: Any
    min_diagonal: Any
    asymmetry: Any
    tolerance: float
    sym_tolerance: float
    finite: Any


def _scaled(X, sinv):
    return X * sinv[..., :, None] * sinv[..., None, :]


def weight_diagnostics(M, *, definite: bool, xp=np, eps: float | None = None) -> WeightDiagnostics:
    """Scale-invariant symmetry and (semi)definiteness test of a weight ``M (..., k, k)``, k >= 1.

    Per entry, so that any positive rescaling of ``M`` and any spread of magnitudes along its
    diagonal give the same verdict. With ``d_i = max(|M_ii|, tiny)`` (``tiny``: the dtype's
    smallest normal number) and ``C_ij = sym(M)_ij / sqrt(d_i d_j)``:

    * symmetric: ``|M_ij - M_ji| <= PSD_TOL k eps sqrt(d_i d_j)``;
    * semidefinite: ``M_ii >= 0`` and ``eigvalsh(C).min() >= -PSD_TOL k eps`` (so a row whose
      diagonal is 0 must be zero, up to ``sqrt(PSD_TOL k eps tiny M_jj)``);
    * definite: ``M_ii > 0`` and ``eigvalsh(C).min() > PD_TOL k eps``;

    ``eps`` is that of ``M``'s dtype unless given (pass the input's eps when ``M`` was upcast).

    Args:
        M: ``(..., k, k)`` NumPy or JAX array; non-finite entries give ``ok = False``.
        definite: test positive definite (P) instead of positive semidefinite (Q, S).
        xp: ``numpy`` (eager, on host, computed in float64 but judged with ``M``'s eps) or
            ``jax.numpy`` (traceable under ``jit``/``vmap``, computed in ``M``'s dtype).
        eps: override the machine epsilon the verdict uses.

    Returns:
        :class:`WeightDiagnostics`; ``.ok`` is the verdict, ``.margin`` a continuous version.
    """
    M = xp.asarray(M)
    dtype = M.dtype if jnp.issubdtype(M.dtype, jnp.floating) else jnp.result_type(float)
    info = jnp.finfo(dtype)
    eps = float(info.eps) if eps is None else float(eps)
    tiny = float(info.tiny)
    M = M.astype(np.float64) if xp is np else M.astype(dtype)
    k = M.shape[-1]
    sym_tol = PSD_TOL * k * eps
    tol = (PD_TOL if definite else PSD_TOL) * k * eps
    finite = xp.all(xp.isfinite(M), axis=(-2, -1))
    M = xp.where(xp.isfinite(M), M, 0.0)
    d = xp.diagonal(M, axis1=-2, axis2=-1)
    sinv = 1.0 / xp.sqrt(xp.maximum(xp.abs(d), tiny))
    MT = xp.swapaxes(M, -1, -2)
    asymmetry = xp.max(xp.abs(_scaled(M - MT, sinv)), axis=(-2, -1))
    # |C_ij| > 1 already makes a 2x2 minor indefinite: clipping at 2 keeps every verdict and
    # keeps overflowed entries out of eigvalsh
    C = xp.clip(_scaled(0.5 * (M + MT), sinv), -2.0, 2.0)
    lam = xp.min(xp.linalg.eigvalsh(C), axis=-1)
    min_diag = xp.min(d, axis=-1)
    structural = finite & (asymmetry <= sym_tol) & ((min_diag > 0) if definite else
                                                    (min_diag >= 0))
    margin = xp.where(structural, lam - tol if definite else lam + tol, -xp.inf)
    ok = (margin > 0) if definite else (margin >= 0)
    return WeightDiagnostics(ok, margin, lam, min_diag, asymmetry, tol, sym_tol, finite)


def check_weight(name: str, M, *, definite: bool) -> None:
    """Eager wrapper of :func:`weight_diagnostics` on a concrete ``(k, k)`` matrix.

    Raises:
        ValueError: naming ``name`` (e.g. ``"weights.P"``), what failed and a remedy.
    """
    M = np.asarray(M)
    r = weight_diagnostics(M, definite=definite, xp=np)
    if bool(r.ok):
        return
    short = name.rsplit(".", 1)[-1]
    what = "positive definite" if definite else "positive semidefinite"
    if not bool(r.finite):
        raise ValueError(f"{name} contains NaN or inf")
    if float(r.asymmetry) > r.sym_tolerance:
        kind = f"{M.dtype} tolerance {PSD_TOL:g}*k*eps = {r.sym_tolerance:.3g}"
        s = np.sqrt(np.maximum(np.abs(np.diag(M).astype(np.float64)), np.finfo(M.dtype).tiny))
        rel = np.abs(M.astype(np.float64) - M.T) / s[:, None] / s[None, :]
        i, j = np.unravel_index(np.argmax(rel), rel.shape)
        raise ValueError(
            f"{name} must be symmetric, got {short}[{i},{j}] = {M[i, j]:.6g} but {short}[{j},{i}]"
            f" = {M[j, i]:.6g} (asymmetry {float(r.asymmetry):.3g} relative to "
            f"sqrt({short}[{i},{i}] {short}[{j},{j}]), {kind}); pass ({short} + {short}.T) / 2"
        )
    d = np.diag(M)
    i = int(np.argmin(d))
    if d[i] < 0 or (definite and d[i] == 0):
        sign = "negative" if d[i] < 0 else "zero"
        why = ("every control input needs a positive weight" if definite else
               "a weight on the error cannot be negative; check the sign (clip rounding-level "
               "negative entries to 0)")
        raise ValueError(f"{name} must be {what}, but its diagonal entry {short}[{i},{i}] = "
                         f"{d[i]:.6g} is {sign}: {why}")
    lam = float(r.min_eigenvalue)
    kind = f"{M.dtype} tolerance {PD_TOL if definite else PSD_TOL:g}*k*eps = {r.tolerance:.3g}"
    bound = f"<= {r.tolerance:.3g}" if definite else f"< -{r.tolerance:.3g}"
    why = ("it is singular or indefinite to working precision; weaken the off-diagonal "
           "couplings (or use float64)" if definite else
           "it has a negative direction: an off-diagonal entry is too large "
           f"(|{short}_ij| <= sqrt({short}_ii {short}_jj) is necessary), or a row whose "
           "diagonal is 0 is not all zero")
    raise ValueError(
        f"{name} must be {what}: scaled by its diagonal, diag({short})^-1/2 {short} "
        f"diag({short})^-1/2 has smallest eigenvalue {lam:.3g} {bound} ({kind}); {why}"
    )


def check_values(system, W: Weights, reference, x0, dt: float, method: str, horizon: str):
    """Eager value checks on whatever is concrete (tracers are skipped)."""
    for name, value in [("system.A", system.A), ("system.B", system.B), ("system.D", system.D),
                        ("weights.Q", W.Q), ("weights.P", W.P), ("weights.S", W.S),
                        ("reference", reference), ("x0", x0)]:
        if value is not None:
            _check_finite(name, value)
    mats = [concrete(a) for a in (*system, W.Q, W.P, W.S)]
    if any(m is None for m in mats[3:]):
        return
    A, B, D, Q, P, S = mats
    check_weight("weights.P", P, definite=True)
    check_weight("weights.Q", Q, definite=False)
    check_weight("weights.S", S, definite=False)
    if A is None or B is None or D is None:
        return
    Qx = D.T @ Q @ D
    if horizon != "finite":
        if not are.is_stabilizable(A, B):
            raise ValueError("(system.A, system.B) is not stabilisable: horizon='infinite' needs "
                             "every mode with Re(lambda) >= 0 to be controllable")
        # the discrete ARE solver (doubling) needs full detectability, the continuous one
        # only no unobserved mode on the imaginary axis (see lqtjax.core.are)
        full = method == "discrete"
        if not are.is_detectable(A, Qx, boundary_only=not full):
            where = "unstable or marginal" if full else "marginal (imaginary-axis)"
            raise ValueError(f"(system.A, D' Q D) has an unobserved {where} mode: "
                             f"horizon='infinite' with method={method!r} needs it observed "
                             "through Q; weight that output or use horizon='finite'")
    if method == "continuous":
        H = np.block([[A, -B @ np.linalg.solve(P, B.T)], [-Qx, -A.T]])
        rho = float(np.max(np.abs(np.linalg.eigvals(H.astype(np.float64)))))
        bound = CONTINUOUS_RHO_DT_MAX[np.dtype(A.dtype).itemsize]
        if rho * dt > bound * (1.0 + CONTINUOUS_RHO_DT_RTOL):  # a rounding above is admitted
            raise ValueError(
                f"dt={dt} is too large for method='continuous' in {np.dtype(A.dtype).name}: the "
                f"fastest mode of the Hamiltonian is {rho:.4g} rad/s, and the exact step is "
                f"accurate only for rho*dt <= {bound} (dt <= {bound / rho:.3g}); reduce dt, "
                "solve in float64, or use method='discrete'"
            )
