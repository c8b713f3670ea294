"""Hydraulic joint servos: the third-order joint (7)-(9) and its P gain, the plant side of §6.

:class:`ServoParams` describes a servo (the plants carry it: :mod:`lqtjax.mjx_plants`); the §6
control laws (:mod:`lqtjax.laws.hydraulic`) take it as their design model.
"""

from __future__ import annotations

from typing import NamedTuple

from lqtjax.systems import LinearSystem, hydraulic_servo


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
