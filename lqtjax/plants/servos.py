"""Hydraulic joint servos: the third-order joint (7)-(9) and its P gain, the plant side of §6.

:class:`ServoParams` describes a servo as the third-order joint (7)-(9) with its P gain; the §6
control laws (:mod:`lqtjax.laws.hydraulic`) take it as their design model.
:class:`HydraulicParams` is the same servo as the load-pressure model (5)-(6) that the MJX
hydraulic arm carries per joint (:func:`hydraulic_params`, :func:`third_order_params` convert).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.plants import systems
from lqtjax.plants.systems import LinearSystem, hydraulic_servo


class ServoParams(NamedTuple):
    """One hydraulic joint (7)-(9) and its P controller.

    Attributes:
        omega_h: hydraulic resonance [rad/s]; zeta: relative damping [-];
        K: velocity gain [rad/s per valve unit]; kp: position gain [valve unit per rad].
    """

    omega_h: float
    zeta: float
    K: float
    kp: float

    @property
    def bandwidth(self) -> float:
        """The servo bandwidth ``K Kp`` [rad/s] of the simplified model (39) under (44)."""
        return self.K * self.kp


# TR400 joint 1 as used here. The paper gives only the servo bandwidth K Kp = 18.5 rad/s and the
# range 0.2 < zeta < 0.7. K = 1 puts the gain in Kp = 18.5. omega_h = 50 rad/s and zeta = 0.35
# keep the third-order P loop stable with margin (Routh: 2 zeta omega_h = 35 > K Kp = 18.5, also
# under the 100 Hz sample-and-hold) while leaving a lightly damped hydraulic mode (about
# -6.2 ± 44j rad/s, damping ratio 0.14, sampled) for a step in the command to excite.
TR400_JOINT1 = ServoParams(omega_h=50.0, zeta=0.35, K=1.0, kp=18.5)


def servo_plant(params: ServoParams, dtype=None) -> LinearSystem:
    """The full third-order joint (7)-(9) of ``params``."""
    return hydraulic_servo(params.omega_h, params.zeta, params.K, dtype)


class HydraulicParams(NamedTuple):
    """Per-joint load-pressure servo (5)-(6), each ``(nv,)``: ``p_L' = C p_L + D q' + B u_v``,
    ``tau = D_m p_L`` (``C < 0`` in 1/s, ``D < 0``, ``B > 0``, ``D_m > 0`` torque per pressure)."""

    C: Array
    D: Array
    B: Array
    D_m: Array


def hydraulic_params(
    omega_h: ArrayLike,
    zeta: ArrayLike,
    K: ArrayLike,
    inertia: ArrayLike,
    displacement: ArrayLike = 1.0,
) -> HydraulicParams:
    """Servo parameters (5)-(6) from the third-order joint model (7)-(9), per joint ``(nv,)``.

    ``C = -2 zeta omega_h``, ``D = -omega_h^2 J / D_m``, ``B = K omega_h^2 J / D_m`` with ``J``
    the joint inertia (e.g. ``mjx_plants.joint_inertia``) and ``D_m`` the motor displacement
    (torque per unit pressure; the default 1 measures ``p_L`` in N m);
    :func:`lqtjax.plants.systems.servo_to_load_pressure`
    per joint (its ``Dq, Kv`` are ``D, B`` here).
    """
    args = (omega_h, zeta, K, inertia, displacement)
    w, z, k, J, dm = jnp.broadcast_arrays(*(jnp.asarray(a, float) for a in args))
    return HydraulicParams(*systems.servo_to_load_pressure(w, z, k, J, dm), D_m=dm)


def third_order_params(params: HydraulicParams, inertia: ArrayLike) -> tuple[Array, Array, Array]:
    """Inverse of :func:`hydraulic_params`: ``(omega_h, zeta, K)`` of (7)-(9) for inertia ``J``."""
    w = jnp.sqrt(-params.D_m * params.D / jnp.asarray(inertia))
    return w, -params.C / (2.0 * w), -params.B / params.D
