"""Tuning the LQT weights by gradient descent through closed-loop rollouts.

Modules: ``_objective`` (parameters, loss terms), ``_problems`` (one factory per plant),
``_loop`` (the optimiser and evaluation).

The paper sets its weights by hand (§5: ``q_ii = 1e4, p_ii = 1``; §6: ``Q = Kp^2, P = 1``). Here
they are tuned: the per-axis log-weights (:class:`TuningParams`) go through ``lqt.solve``
(15)-(19), the sampled law (13) and a batch of simulated rollouts into a scalar loss
(:class:`Objective`: tracking error, effort and smooth penalties on the actuator limits), and
``optax`` descends its gradient.

A *problem* is a small NamedTuple of pure functions (:class:`TuningProblem`, optax-style), made
by a factory for each plant:

* :func:`linear_problem` -- no MJX: the ideal closed loop of a linear model is the optimal
  trajectory (19) itself (the double integrator (3)-(4) for computed torque); fast starts.
* :func:`computed_torque_problem` -- an MJX arm under computed torque, joint (2) or task space
  (§5), with joint torque limits.
* :func:`hydraulic_problem` -- an MJX hydraulic arm (5)-(6) under independent joint P control
  (47) with the LQT feedforward of the simplified model (39)-(43), with valve and pressure limits.

:func:`tune` runs the optimiser (jit-compiled step, forward or reverse mode, early stopping,
history); :func:`evaluate` and :func:`compare` score weights on held-out references.
:func:`tune`, :func:`value_and_grad` and :func:`evaluate` are the entry points that jit (cached
per problem, mask and shapes); the problems' functions are pure and never jit.

Example (the §5 arm, torque limits, forward mode chosen for 2 trainable weights)::

    plant = lqt.mjx_plants.computed_torque_plant("two_link", space="task")
    problem = tuning.computed_torque_problem(plant, tau_max=(20.0, 5.0))
    only_q = tuning.TuningParams(log_q=True, log_p=False)   # Q/P is all that matters
    res = tuning.tune(problem, problem.init(), train, steps=50, trainable=only_q)
    tuning.compare(problem, held_out, {"paper": problem.init(), "tuned": res})
"""

from lqtjax.tuning._loop import (
    FORWARD_MAX_PARAMS,
    MODES,
    TuneResult,
    compare,
    digests,
    evaluate,
    gradient_mode,
    improvement,
    tune,
    value_and_grad,
)
from lqtjax.tuning._objective import (
    PAPER_WEIGHTS,
    LossTerms,
    Objective,
    TuningParams,
    init_params,
    loss_terms,
    to_kp,
    to_weights,
)
from lqtjax.tuning._problems import (
    TuningProblem,
    computed_torque_problem,
    hydraulic_problem,
    linear_problem,
)

__all__ = [
    "FORWARD_MAX_PARAMS",
    "MODES",
    "PAPER_WEIGHTS",
    "LossTerms",
    "Objective",
    "TuneResult",
    "TuningParams",
    "TuningProblem",
    "compare",
    "computed_torque_problem",
    "digests",
    "evaluate",
    "gradient_mode",
    "hydraulic_problem",
    "improvement",
    "init_params",
    "linear_problem",
    "loss_terms",
    "to_kp",
    "to_weights",
    "tune",
    "value_and_grad",
]
