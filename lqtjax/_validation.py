"""Input checks for :func:`lqtjax.solve`.

Shape checks run at trace time (they also fire under a user's ``jit``). Value checks (finite,
symmetric, definite, stabilisable, dt small enough for RK4) run only on concrete arrays: under a
user's ``jit``/``vmap``/``grad`` the traced values are skipped, and a failing problem shows up as
non-finite ``Solution.cost`` instead.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from lqtjax import are
from lqtjax.schemes import CONTINUOUS_RHO_DT_MAX
from lqtjax.systems import LinearSystem
from lqtjax.weights import Weights

METHODS = ("continuous", "discrete")
HORIZONS = ("finite", "infinite", "infinite_paper")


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


def result_dtype(*arrays):
    """The floating dtype the solve runs in: the inputs' promoted dtype (default float if int)."""
    # lists and Python numbers are weakly typed: they follow the arrays' dtype
    arrays = [a for a in arrays if a is not None and not isinstance(a, list | tuple)]
    dtype = jnp.result_type(*arrays)
    if jnp.issubdtype(dtype, jnp.complexfloating):
        raise TypeError(f"inputs must be real, got dtype {dtype} (system, weights, reference, x0)")
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return dtype


def check_system(system) -> None:
    """Shape checks of ``A (n, n)``, ``B (n, m)``, ``D (p, n)``."""
    if not isinstance(system, LinearSystem):
        raise TypeError(f"system must be an lqtjax.LinearSystem, got {type(system).__name__}")
    A, B, D = (jnp.shape(a) for a in system)
    if len(A) != 2 or A[0] != A[1]:
        raise ValueError(f"system.A must be square (n, n), got shape {A}")
    n = A[0]
    if len(B) != 2 or B[0] != n:
        raise ValueError(f"system.B must have shape ({n}, m) since A is {n}x{n}, got shape {B}")
    if len(D) != 2 or D[1] != n:
        raise ValueError(f"system.D must have shape (p, {n}) since A is {n}x{n}, got shape {D}")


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


def _check_symmetric(name: str, M: np.ndarray, definite: bool) -> None:
    """Symmetric and positive (semi)definite, with tolerances relative to the matrix's scale."""
    scale = float(np.max(np.abs(M)))
    tol = 1e3 * np.finfo(M.dtype).eps * scale  # purely relative: weights may be scaled freely
    if np.max(np.abs(M - M.T)) > tol:
        raise ValueError(f"weights.{name} must be symmetric, got asymmetry {np.abs(M - M.T).max()}")
    lam = np.linalg.eigvalsh(M.astype(np.float64)).min()
    if definite and (scale == 0.0 or lam <= tol):
        raise ValueError(f"weights.{name} must be positive definite, got smallest eigenvalue {lam}")
    if not definite and lam < -tol:
        raise ValueError(
            f"weights.{name} must be positive semidefinite, got smallest eigenvalue {lam}"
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
    _check_symmetric("P", P, definite=True)
    _check_symmetric("Q", Q, definite=False)
    _check_symmetric("S", S, definite=False)
    if A is None or B is None or D is None:
        return
    Qx = D.T @ Q @ D
    if horizon != "finite":
        if not are.is_stabilizable(A, B):
            raise ValueError("(system.A, system.B) is not stabilisable: horizon='infinite' needs "
                             "every mode with Re(lambda) >= 0 to be controllable")
        # the discrete ARE solver (doubling) needs full detectability, the continuous one
        # only no unobserved mode on the imaginary axis (see lqtjax.are)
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
        if rho * dt > bound:
            raise ValueError(
                f"dt={dt} is too large for method='continuous' in {np.dtype(A.dtype).name}: the "
                f"fastest mode of the Hamiltonian is {rho:.4g} rad/s, and the exact step is "
                f"accurate only for rho*dt <= {bound} (dt <= {bound / rho:.3g}); reduce dt, "
                "solve in float64, or use method='discrete'"
            )
