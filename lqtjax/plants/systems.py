"""Plants as linear time-invariant models ``x' = A x + B u``, ``y = D x`` (paper eqs. (10)-(11)).

Every constructor returns a :class:`LinearSystem`; the solver never needs to know which plant it is.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.system import LinearSystem, rest_state  # noqa: F401 (re-exported)


def double_integrator(dof: int = 1, dtype=None) -> LinearSystem:
    """The computed-torque equivalent model (3)-(4), one double integrator per joint or task axis.

    State ``x = (x1, x2)`` with ``x1 = q`` (positions, ``(dof,)``) and ``x2 = q'`` (velocities),
    input ``u`` the transformed control (accelerations, ``(dof,)``), output ``y = x1``.

    Args:
        dof: number of joints (or task-space axes).
        dtype: floating dtype; default is JAX's default float (float64 under ``jax_enable_x64``).

    Returns:
        ``LinearSystem`` with ``A (2*dof, 2*dof)``, ``B (2*dof, dof)``, ``D (dof, 2*dof)``.
    """
    if not isinstance(dof, int) or isinstance(dof, bool) or dof < 1:
        raise ValueError(f"dof must be a positive int, got {dof!r}")
    eye = jnp.eye(dof, dtype=dtype)
    zero = jnp.zeros((dof, dof), dtype=eye.dtype)
    A = jnp.block([[zero, eye], [zero, zero]])
    B = jnp.concatenate([zero, eye], axis=0)
    D = jnp.concatenate([eye, zero], axis=1)
    return LinearSystem(A, B, D)


# ----------------------------------------------------------------------------- more plants


def _param_dtype(dtype, *params):
    """The dtype of the plant matrices: ``dtype`` if given, else that of the parameters."""
    if dtype is not None:
        return jnp.dtype(dtype)
    return jnp.result_type(*params, 0.0)


def _check_param(
    name: str, value, *, positive: bool = False, nonnegative: bool = False, nonzero: bool = False
) -> None:
    """Check a scalar parameter; value checks are skipped under tracing."""
    if jnp.ndim(value) != 0:
        raise ValueError(f"{name} must be a scalar, got shape {jnp.shape(value)}")
    try:
        v = float(value)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return
    bad = (positive and not v > 0) or (nonnegative and v < 0) or (nonzero and v == 0)
    if not math.isfinite(v) or bad:
        want = "positive" if positive else "nonnegative" if nonnegative else "nonzero"
        want = want if bad else "finite"
        raise ValueError(f"{name} must be {want} and finite, got {v!r}")


def hydraulic_servo(omega_h: ArrayLike, zeta: ArrayLike, K: ArrayLike, dtype=None) -> LinearSystem:
    """Independent-joint hydraulic servo (7)-(9), one joint.

    ``z1' = z2``, ``z2' = z3``, ``z3' = -omega_h^2 z2 - 2 zeta omega_h z3 + K omega_h^2 v``, with
    state ``z = (q, q', q'')``, input ``v`` (valve command) and output ``q``.

    Args:
        omega_h: hydraulic undamped resonance frequency [rad/s], positive.
        zeta: relative damping [-], nonnegative (usually ``0.2 < zeta < 0.7``).
        K: velocity gain [rad/s per valve unit]: ``q' -> K v`` at steady state; nonzero.
        dtype: floating dtype; default follows the parameters (JAX's default float for Python
            numbers).

    Returns:
        ``LinearSystem`` with ``A (3, 3)``, ``B (3, 1)``, ``D (1, 3)``.
    """
    _check_param("omega_h", omega_h, positive=True)
    _check_param("zeta", zeta, nonnegative=True)
    _check_param("K", K, nonzero=True)
    dt = _param_dtype(dtype, omega_h, zeta, K)
    w, z, k = (jnp.asarray(x, dt) for x in (omega_h, zeta, K))
    zero, one = jnp.zeros((), dt), jnp.ones((), dt)
    A = jnp.stack(
        [
            jnp.stack([zero, one, zero]),
            jnp.stack([zero, zero, one]),
            jnp.stack([zero, -(w**2), -2 * z * w]),  # (9)
        ]
    )
    B = jnp.stack([zero, zero, k * w**2])[:, None]
    D = jnp.array([[1.0, 0.0, 0.0]], dt)
    return LinearSystem(A, B, D)


def single_integrator(K: ArrayLike = 1.0, dtype=None) -> LinearSystem:
    """The simplified hydraulic joint (39): ``z1' = K v`` (fast actuator dynamics neglected).

    Args:
        K: velocity gain [rad/s per valve unit], nonzero.
        dtype: floating dtype; default follows ``K``.

    Returns:
        ``LinearSystem`` with ``A = [[0]]``, ``B = [[K]]``, ``D = [[1]]``.
    """
    _check_param("K", K, nonzero=True)
    dt = _param_dtype(dtype, K)
    return LinearSystem(
        jnp.zeros((1, 1), dt), jnp.reshape(jnp.asarray(K, dt), (1, 1)), jnp.ones((1, 1), dt)
    )


def load_pressure_joint(
    J: ArrayLike, C: ArrayLike, Dq: ArrayLike, Kv: ArrayLike, Dm: ArrayLike, dtype=None
) -> LinearSystem:
    """One rigid joint driven by a hydraulic actuator, load pressure as state, (1), (5)-(6).

    ``J q'' = tau = Dm p_L`` (eqs. (1), (6), no gravity or friction) and
    ``p_L' = C p_L + Dq q' + Kv u_v`` (eq. (5), the paper's ``C``, ``D``, ``B = K_v`` for one
    joint). State ``x = (q, q', p_L)``, input ``u_v`` (valve command), output ``q``. In terms of
    the fluid bulk modulus ``beta``, the compressed volume ``V``, the leakage coefficient ``C_tp``
    and the valve flow gain ``K_q`` (Merritt): ``C = -4 beta C_tp / V``, ``Dq = -4 beta Dm / V``,
    ``Kv = 4 beta K_q / V``.

    Args:
        J: joint inertia [kg m^2], positive.
        C: pressure decay rate [1/s], typically negative (leakage).
        Dq: pressure change per joint velocity [Pa/rad], with ``Dm Dq < 0``.
        Kv: pressure rate per valve command [Pa/s per valve unit], nonzero.
        Dm: motor displacement [m^3/rad] (torque per load pressure [N m / Pa]), nonzero.
        dtype: floating dtype; default follows the parameters.

    Returns:
        ``LinearSystem`` with ``A (3, 3)``, ``B (3, 1)``, ``D (1, 3)``; see
        :func:`load_pressure_to_servo` for the equivalent (7)-(9).
    """
    _check_param("J", J, positive=True)
    _check_param("C", C)
    _check_param("Dq", Dq)
    _check_param("Kv", Kv, nonzero=True)
    _check_param("Dm", Dm, nonzero=True)
    dt = _param_dtype(dtype, J, C, Dq, Kv, Dm)
    j, c, dq, kv, dm = (jnp.asarray(x, dt) for x in (J, C, Dq, Kv, Dm))
    zero, one = jnp.zeros((), dt), jnp.ones((), dt)
    A = jnp.stack(
        [
            jnp.stack([zero, one, zero]),
            jnp.stack([zero, zero, dm / j]),  # (1), (6): J q'' = Dm p_L
            jnp.stack([zero, dq, c]),  # (5)
        ]
    )
    B = jnp.stack([zero, zero, kv])[:, None]
    D = jnp.array([[1.0, 0.0, 0.0]], dt)
    return LinearSystem(A, B, D)


def load_pressure_to_servo(
    J: ArrayLike, C: ArrayLike, Dq: ArrayLike, Kv: ArrayLike, Dm: ArrayLike
) -> tuple[Array, Array, Array]:
    """The servo parameters ``(omega_h, zeta, K)`` of (7)-(9) equal to :func:`load_pressure_joint`.

    Eliminating ``p_L = J q'' / Dm`` gives ``q''' = C q'' + (Dm Dq / J) q' + (Dm Kv / J) u_v``,
    which is (9) with ``z3 = q'' = (Dm / J) p_L``, ``v = u_v`` and

    * ``omega_h^2 = -Dm Dq / J`` (requires ``Dm Dq < 0``),
    * ``2 zeta omega_h = -C``,
    * ``K omega_h^2 = Dm Kv / J``, i.e. ``K = -Kv / Dq``.

    With Merritt's coefficients (see :func:`load_pressure_joint`) ``omega_h^2 = 4 beta Dm^2 /
    (V J)`` and ``K = K_q / Dm``: this is the paper's ``K = K_v / D_m``, whose ``K_v`` is the valve
    flow gain, the ``4 beta / V`` factor of this function's ``Kv`` being absorbed. The state
    transform is ``z = diag(1, 1, Dm / J) x``.

    Args: as :func:`load_pressure_joint` (without ``dtype``).

    Returns:
        ``(omega_h [rad/s], zeta [-], K [rad/s per valve unit])`` as scalar arrays.
    """
    J, C, Dq, Kv, Dm = (jnp.asarray(x) for x in (J, C, Dq, Kv, Dm))
    w2 = -Dm * Dq / J
    try:
        bad = float(w2) <= 0
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        bad = False
    if bad:
        raise ValueError(
            f"omega_h^2 = -Dm*Dq/J must be positive (Dm and Dq of opposite signs), got {float(w2)}"
        )
    omega_h = jnp.sqrt(w2)
    return omega_h, -C / (2 * omega_h), Dm * Kv / (J * w2)


def servo_to_load_pressure(
    omega_h: ArrayLike, zeta: ArrayLike, K: ArrayLike, J: ArrayLike, Dm: ArrayLike
) -> tuple[Array, Array, Array]:
    """Inverse of :func:`load_pressure_to_servo`: ``(C, Dq, Kv)`` for given ``J`` and ``Dm``.

    ``C = -2 zeta omega_h``, ``Dq = -omega_h^2 J / Dm``, ``Kv = K omega_h^2 J / Dm``.

    Args:
        omega_h: [rad/s]; zeta: [-]; K: [rad/s per valve unit]; J: [kg m^2]; Dm: [m^3/rad].

    Returns:
        ``(C [1/s], Dq [Pa/rad], Kv [Pa/s per valve unit])`` as scalar arrays.
    """
    w, z, k, j, dm = (jnp.asarray(x) for x in (omega_h, zeta, K, J, Dm))
    return -2 * z * w, -(w**2) * j / dm, k * w**2 * j / dm


def acceleration_feedforward_error_form(dof: int = 1, dtype=None) -> LinearSystem:
    """The error system under acceleration feedforward (21)-(22): ``Δq'' = u``.

    With ``u_total = u + q0''`` the plant (3)-(4) ``q'' = u_total`` becomes (21)
    ``q'' = u + q0''``, i.e. (22) ``Δq'' = u`` for ``Δq = q - q0``. The matrices are those of
    :func:`double_integrator`, read in error coordinates: state ``(Δq, Δq')``, input ``u`` (the
    feedback part of the acceleration), output ``Δq``. Tracking then is regulation: the
    reference for this system is zero, the cost is (20) and the optimal law is (25).

    Args:
        dof: number of joints.
        dtype: floating dtype.

    Returns:
        ``LinearSystem`` as :func:`double_integrator` ``(dof, dtype)``.
    """
    return double_integrator(dof, dtype)


# ----------------------------------------------------------------------------- per-axis plants

# The §6 servo of the paper's study (lqtjax.laws.TR400_JOINT1): omega_h = 50 rad/s, zeta = 0.35,
# K = 1 rad/s per valve unit. Kept here so that plants never import the control laws.
SERVO_OMEGA_H, SERVO_ZETA, SERVO_K = 50.0, 0.35, 1.0


def _check_dof(dof) -> None:
    if not isinstance(dof, int) or isinstance(dof, bool) or dof < 1:
        raise ValueError(f"dof must be a positive int, got {dof!r}")


def _chain(dof: int, last_row: Array, b: Array, dtype) -> LinearSystem:
    """``k`` integrators per axis, state blocks ``(q, q', ..., q^(k-1))`` each ``(dof,)``.

    ``last_row (k,)`` gives ``q^(k) = sum_j last_row[j] q^(j) + b u`` (the same on every axis).
    """
    k = last_row.shape[0]
    eye = jnp.eye(dof, dtype=dtype)
    A = jnp.kron(jnp.eye(k, k, 1, dtype=dtype), eye)
    A = A.at[(k - 1) * dof:, :].set(jnp.kron(last_row[None, :], eye))
    B = jnp.kron(jnp.zeros((k, 1), dtype).at[-1, 0].set(b), eye)
    D = jnp.kron(jnp.zeros((1, k), dtype).at[0, 0].set(1.0), eye)
    return LinearSystem(A, B, D)


def triple_integrator(dof: int = 1, dtype=None) -> LinearSystem:
    """A triple integrator per axis, jerk input: ``q''' = u``.

    The acceleration is a state, so it is continuous: a trajectory from rest starts with zero
    acceleration (no jump of ``q''`` at ``t = 0``, unlike :func:`double_integrator`, whose
    acceleration is the control).

    State ``x = (q, q', q'')``, three ``(dof,)`` blocks; input ``u = q'''`` ``(dof,)``; output
    ``y = q``.

    Returns:
        ``LinearSystem`` with ``A (3 dof, 3 dof)``, ``B (3 dof, dof)``, ``D (dof, 3 dof)``.
    """
    _check_dof(dof)
    dtype = jnp.dtype(dtype) if dtype is not None else jnp.result_type(float)
    return _chain(dof, jnp.zeros((3,), dtype), jnp.ones((), dtype), dtype)


def hydraulic_axes(dof: int = 1, omega_h: ArrayLike = SERVO_OMEGA_H,
                   zeta: ArrayLike = SERVO_ZETA, K: ArrayLike = SERVO_K,
                   dtype=None) -> LinearSystem:
    """The hydraulic servo (7)-(9) on each of ``dof`` independent axes.

    ``q''' = -omega_h^2 q' - 2 zeta omega_h q'' + K omega_h^2 v`` per axis; state
    ``x = (q, q', q'')``, three ``(dof,)`` blocks (the ordering of :func:`triple_integrator`;
    one axis equals :func:`hydraulic_servo`); input ``v`` (valve commands, ``(dof,)``); output
    ``y = q``. Defaults: the paper's §6 joint (``omega_h = 50 rad/s, zeta = 0.35, K = 1``).

    Returns:
        ``LinearSystem`` with ``A (3 dof, 3 dof)``, ``B (3 dof, dof)``, ``D (dof, 3 dof)``.
    """
    _check_dof(dof)
    one = hydraulic_servo(omega_h, zeta, K, dtype)
    return _chain(dof, one.A[2], one.B[2, 0], one.A.dtype)


def state_names(system: LinearSystem, axes, order: int | None = None) -> list[str]:
    """Names of the states of a per-axis chain plant: ``["q0", "q1", "q0_dot", ...]``.

    Args:
        system: the plant.
        axes: names of the ``p`` outputs (e.g. ``["q0", "q1"]``).
        order: integrators per axis (2 for :func:`double_integrator`, 3 for
            :func:`triple_integrator` and :func:`hydraulic_axes`); default
            ``n_states / p`` when that is a whole number, else the states are ``x0, x1, ...``.

    Returns:
        ``n`` names; suffixes ``_dot``, ``_ddot`` for the first and second derivatives.
    """
    axes, n = list(axes), system.n_states
    k = order if order is not None else (n // len(axes) if n % len(axes) == 0 else 0)
    if k not in (1, 2, 3) or k * len(axes) != n:
        return [f"x{i}" for i in range(n)]
    return [f"{a}{suffix}" for suffix in ("", "_dot", "_ddot")[:k] for a in axes]
