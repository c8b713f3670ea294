"""The solver core: the LQ tracking problem (10)-(12) and its solution (13)-(19), nothing else.

Owns the plant container (:mod:`~lqtjax.core.system`), the weights, the two discretisation
*schemes* (continuous exact / discrete ZOH, :mod:`~lqtjax.core.schemes`), the *strategies* that
run the recursions (sequential, blocked, parallel: :mod:`~lqtjax.core.strategies`; the Pallas
kernels: :mod:`~lqtjax.core.fused`), the backward Riccati pass (15)-(16)
(:mod:`~lqtjax.core.riccati`), the adjoint (17)-(18) (:mod:`~lqtjax.core.adjoint`), the forward
pass (19) (:mod:`~lqtjax.core.forward`), the time-varying discrete LQT
(:mod:`~lqtjax.core.tv`, its passes in :mod:`~lqtjax.core.tv_passes`), the iterative LQT of a
nonlinear step function built on them (:mod:`~lqtjax.core.ilqt`, its iteration's parts in
:mod:`~lqtjax.core.ilqt_steps`, its implicit gradient in :mod:`~lqtjax.core.ilqt_implicit`,
its checks in :mod:`~lqtjax.core.ilqt_checks`:
the step is any user function, so the core still knows no plant), the algebraic Riccati
equations (:mod:`~lqtjax.core.are`), input validation, the one-call entry point
(:mod:`~lqtjax.core.solve`, its result in :mod:`~lqtjax.core.solution`) and the prepared plan
that splits it into a reference-independent and a per-reference half
(:mod:`~lqtjax.core.plan`).

May import: jax and numpy only (and ``jax.experimental.pallas`` in :mod:`~lqtjax.core.fused`).
It knows no plant kind, path, file format, plot or MuJoCo; everything else in lqtjax imports it.
"""

from lqtjax.core.plan import Plan, plan_status, prepare, solve_plan

__all__ = ["Plan", "plan_status", "prepare", "solve_plan"]
