"""lqtjax: linear quadratic optimal tracking for manipulator trajectory generation.

Egeland & Lunde, "Trajectory generation for manipulators using linear quadratic optimal
tracking": the Riccati pass (15)-(16), the adjoint (17)-(18) and the optimal trajectory (19) as
reverse/forward ``lax.scan`` passes, batched over references and differentiable.
"""

from lqtjax import are, baselines, references, systems
from lqtjax.are import solve_continuous_are, solve_discrete_are
from lqtjax.baselines import BlendInfeasibleError, BlendTrajectory, parabolic_blend
from lqtjax.discretize import zoh
from lqtjax.riccati import RiccatiSolution
from lqtjax.solve import Solution, feedforward, solve
from lqtjax.systems import LinearSystem, rest_state
from lqtjax.weights import Weights

__version__ = "0.1.0"

__all__ = [
    "BlendInfeasibleError",
    "BlendTrajectory",
    "LinearSystem",
    "RiccatiSolution",
    "Solution",
    "Weights",
    "are",
    "baselines",
    "feedforward",
    "parabolic_blend",
    "references",
    "rest_state",
    "solve",
    "solve_continuous_are",
    "solve_discrete_are",
    "systems",
    "zoh",
]
