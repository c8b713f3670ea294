"""The plants: the paper's as linear models (constructors returning
:class:`lqtjax.core.system.LinearSystem`), and small nonlinear ones as step functions.

:mod:`~lqtjax.plants.systems` -- double and triple integrators (the computed-torque models
(3)-(4)), the hydraulic servo (7)-(9), the simplified model (39), the load-pressure joint (5)-(6);
:mod:`~lqtjax.plants.servos` -- servo parameters (the TR400 joints) and their conversions;
:mod:`~lqtjax.plants.nonlinear` -- small nonlinear plants (pendulum, 2-link arm) as JAX step
functions for :func:`lqtjax.ilqt`.

May import: :mod:`lqtjax.core`. Plants never import control laws, MJX or files.
"""
