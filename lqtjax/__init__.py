"""lqtjax: linear quadratic optimal tracking for manipulator trajectory generation.

Egeland & Lunde, "Trajectory generation for manipulators using linear quadratic optimal
tracking": the Riccati pass (15)-(16), the adjoint (17)-(18) and the optimal trajectory (19) as
reverse/forward ``lax.scan`` passes, batched over references and differentiable.
"""

import importlib

from lqtjax import (
    _xla_flags,  # noqa: F401  (first: sets XLA_FLAGS before jax's backend starts)
    are,
    baselines,
    batch,
    constrained,
    decouple,
    formats,
    interpolate,
    laws,
    metrics,
    plotting,
    references,
    servos,
    systems,
    waypoints,
)
from lqtjax.are import solve_continuous_are, solve_discrete_are
from lqtjax.baselines import BlendInfeasibleError, BlendTrajectory, parabolic_blend
from lqtjax.constrained import ConstrainedSolution, Limits, solve_constrained, time_scale
from lqtjax.discretize import zoh
from lqtjax.interpolate import Trajectory
from lqtjax.riccati import RiccatiSolution
from lqtjax.solve import Solution, check, feedforward, solve, status_messages
from lqtjax.systems import LinearSystem, rest_state
from lqtjax.weights import Weights

__version__ = "0.3.0.dev0"

# Submodules that need MuJoCo MJX are imported on first use, so that ``import lqtjax`` (the core)
# works on a machine without mujoco: ``lqt.mjx_plants``, ``lqt.mjx_control``, ``lqt.mjx_models``,
# ``lqt.torque_limits``, ``lqt.tuning``
# (which needs optax).
_LAZY = ("mjx_control", "mjx_load", "mjx_models", "mjx_plants", "paper", "torque_limits", "tuning")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"lqtjax.{name}")
    raise AttributeError(f"module 'lqtjax' has no attribute {name!r}")


__all__ = [
    "BlendInfeasibleError",
    "BlendTrajectory",
    "ConstrainedSolution",
    "Limits",
    "LinearSystem",
    "RiccatiSolution",
    "Solution",
    "Trajectory",
    "Weights",
    "are",
    "baselines",
    "batch",
    "check",
    "constrained",
    "decouple",
    "feedforward",
    "formats",
    "interpolate",
    "laws",
    "metrics",
    "mjx_control",
    "mjx_load",
    "mjx_models",
    "mjx_plants",
    "paper",
    "parabolic_blend",
    "plotting",
    "references",
    "rest_state",
    "servos",
    "solve",
    "solve_constrained",
    "solve_continuous_are",
    "solve_discrete_are",
    "status_messages",
    "systems",
    "time_scale",
    "torque_limits",
    "tuning",
    "waypoints",
    "zoh",
]
