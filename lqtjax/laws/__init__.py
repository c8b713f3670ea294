"""The paper's control laws, and the closed loops they make with their plants.

§4, computed torque (the plant is the double integrator (3)-(4), ``q'' = u``):

* :func:`acceleration_feedforward` -- (21)-(25): ``u = q0'' + g1 Δq + g2 Δq'`` with the gains of
  the Riccati pass of the error system (22) and the reference velocity and acceleration taken by
  finite differences of the sampled position reference (:func:`finite_differences`).
* :func:`future_reference_feedforward` -- (33)-(38): ``lqt.solve`` on the double integrator,
  ``u = G x - P^-1 B' h``.
* :func:`feedback_only` -- the same gains on the position error, no feedforward (a yardstick).

§6, one hydraulic joint (the third-order plant (7)-(9)) under a sampled controller that measures
position only (the TR400's 100 Hz P controller); every law is ``v_k = -Kp z1_k + f_k``:

* :func:`p_feedback_law` -- (44), ``f = Kp r``;
* :func:`velocity_feedforward_law` -- (46), ``f = Kp r + r' / K``;
* :func:`lqt_simplified_law` -- (41)-(43), ``f = -K h1`` from ``lqt.solve`` on (39);
* :func:`lqt_full_model_law` -- (47) with the sub-optimal ``h`` of the adjoint of the full model
  (7)-(9) closed by (47) (:func:`closed_loop_adjoint`).

:func:`simulate_sampled` runs a law on a plant with sample-and-hold and an exact zero-order-hold
plant between fine steps. The paper's measures of the simulated signals (ramp lag, corner
error, oscillation, path deviation) are in :mod:`lqtjax.paper.metrics`.

The laws are split by concern -- :mod:`lqtjax.laws.computed_torque` (§4),
:mod:`lqtjax.laws.hydraulic` (§6) and :mod:`lqtjax.laws.simulation` (the closed loops) -- and
re-exported here; the servo parameters live with the plants in :mod:`lqtjax.plants.servos`.
"""

from lqtjax.laws.computed_torque import (
    acceleration_feedforward,
    bandwidth_3db,
    closed_loop_poles,
    feedback_only,
    finite_differences,
    future_reference_feedforward,
)
from lqtjax.laws.hydraulic import (
    closed_loop_adjoint,
    hydraulic_laws,
    lqt_full_model_law,
    lqt_simplified_law,
    p_feedback_law,
    simplified_adjoint,
    velocity_feedforward_law,
)
from lqtjax.laws.simulation import (
    Response,
    SampledLaw,
    SampledResponse,
    simulate_affine,
    simulate_sampled,
)
from lqtjax.plants.servos import TR400_JOINT1, ServoParams, servo_plant

__all__ = [
    "TR400_JOINT1",
    "Response",
    "SampledLaw",
    "SampledResponse",
    "ServoParams",
    "acceleration_feedforward",
    "bandwidth_3db",
    "closed_loop_adjoint",
    "closed_loop_poles",
    "feedback_only",
    "finite_differences",
    "future_reference_feedforward",
    "hydraulic_laws",
    "lqt_full_model_law",
    "lqt_simplified_law",
    "p_feedback_law",
    "servo_plant",
    "simplified_adjoint",
    "simulate_affine",
    "simulate_sampled",
    "velocity_feedforward_law",
]
