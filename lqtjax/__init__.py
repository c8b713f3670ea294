"""lqtjax: linear quadratic optimal tracking for manipulator trajectory generation.

Egeland & Lunde, "Trajectory generation for manipulators using linear quadratic optimal
tracking": the Riccati pass (15)-(16), the adjoint (17)-(18) and the optimal trajectory (19) as
reverse/forward ``lax.scan`` passes, batched over references and differentiable.

The subpackages are the layers of the library, each importing only those below it (a test
reads the import graph): ``core`` (the solver) < ``plants``, ``paths``, ``constrained`` <
``mjx``, ``laws``, ``files``, ``batch`` < ``tuning``, ``paper`` < ``cli``. This module only
re-exports the public API. The modules that need MuJoCo MJX (``lqt.mjx``, ``lqt.mjx_plants``,
...) or optax (``lqt.tuning``) are imported on first use, so that ``import lqtjax`` works on a
machine without them.
"""

import importlib
import sys
import warnings

from lqtjax import batch, constrained, core, files, laws, paths, plants
from lqtjax.constrained import (
    ConstrainedSolution,
    Limits,
    segment_scale,
    solve_constrained,
    time_scale,
)
from lqtjax.core import (
    are,
    decouple,
    xla_flags,  # noqa: F401  (first: sets XLA_FLAGS before jax's backend starts)
)
from lqtjax.core.are import solve_continuous_are, solve_discrete_are
from lqtjax.core.discretize import zoh
from lqtjax.core.ilqt import ILQTSettings, ILQTSolution, ilqt
from lqtjax.core.plan import Plan, plan_status, prepare, solve_plan
from lqtjax.core.riccati import RiccatiSolution
from lqtjax.core.solve import Solution, check, feedforward, solve, status_messages
from lqtjax.core.system import LinearSystem, rest_state
from lqtjax.core.tv import TVSolution, TVSystem, solve_tv
from lqtjax.core.weights import Weights
from lqtjax.files import formats
from lqtjax.paper import baseline as baselines
from lqtjax.paper import metrics, plotting
from lqtjax.paper.baseline import BlendInfeasibleError, BlendTrajectory, parabolic_blend
from lqtjax.paths import references, waypoints
from lqtjax.paths import trajectory as interpolate
from lqtjax.paths.trajectory import Trajectory
from lqtjax.plants import nonlinear, servos, systems

__version__ = "0.3.0.dev0"

# Imported on first attribute access (they need mujoco or optax): lqt.mjx and its submodules
# under their names of release 0.2 (lqt.mjx_plants is lqtjax.mjx.plants, ...), lqt.tuning,
# lqt.paper, lqt.cli.
_LAZY = {
    "mjx": "lqtjax.mjx",
    "mjx_control": "lqtjax.mjx.control",
    "mjx_load": "lqtjax.mjx.load",
    "mjx_models": "lqtjax.mjx.models",
    "mjx_plants": "lqtjax.mjx.plants",
    "torque_limits": "lqtjax.mjx.torque_limits",
    "tuning": "lqtjax.tuning",
    "paper": "lqtjax.paper",
    "cli": "lqtjax.cli",
}

# Module paths of release 0.2 -> their home now (CHANGELOG.md, 0.3.0): ``import lqtjax.systems``
# still works, with a DeprecationWarning. Not ``lqtjax.solve``: that name is the function
# ``lqt.solve``, and importing a module under it would replace the function on the package.
_MOVED = {
    "lqtjax.adjoint": "lqtjax.core.adjoint", "lqtjax.are": "lqtjax.core.are",
    "lqtjax.baselines": "lqtjax.paper.baseline", "lqtjax.decouple": "lqtjax.core.decouple",
    "lqtjax.discretize": "lqtjax.core.discretize", "lqtjax.formats": "lqtjax.files.formats",
    "lqtjax.interpolate": "lqtjax.paths.trajectory", "lqtjax.io": "lqtjax.files.atomic",
    "lqtjax.maps": "lqtjax.core.step_maps", "lqtjax.metrics": "lqtjax.paper.metrics",
    "lqtjax.mjx_control": "lqtjax.mjx.control", "lqtjax.mjx_load": "lqtjax.mjx.load",
    "lqtjax.mjx_models": "lqtjax.mjx.models", "lqtjax.mjx_plants": "lqtjax.mjx.plants",
    "lqtjax.numerics": "lqtjax.core.numerics", "lqtjax.pallas_scan": "lqtjax.core.fused",
    "lqtjax.pipeline": "lqtjax.cli.pipeline", "lqtjax.plotting": "lqtjax.paper.plotting",
    "lqtjax.references": "lqtjax.paths.references", "lqtjax.riccati": "lqtjax.core.riccati",
    "lqtjax.schemes": "lqtjax.core.schemes", "lqtjax.servos": "lqtjax.plants.servos",
    "lqtjax.strategies": "lqtjax.core.strategies",
    "lqtjax.systems": "lqtjax.plants.systems", "lqtjax.torque_limits": "lqtjax.mjx.torque_limits",
    "lqtjax.trajectory": "lqtjax.core.forward", "lqtjax.tuning.command": "lqtjax.cli.tune",
    "lqtjax.waypoints": "lqtjax.paths.waypoints", "lqtjax.weights": "lqtjax.core.weights",
}


class _MovedModules:
    """Finds a module of release 0.2 under its old path and hands out the module at its new one."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in _MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        warnings.warn(f"{spec.name} moved to {_MOVED[spec.name]} (lqtjax 0.3); import it from "
                      "there", DeprecationWarning, stacklevel=3)
        return importlib.import_module(_MOVED[spec.name])

    def exec_module(self, module):
        pass


if not any(isinstance(f, _MovedModules) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedModules())


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(_LAZY[name])
    raise AttributeError(f"module 'lqtjax' has no attribute {name!r}")


__all__ = [
    "BlendInfeasibleError",
    "BlendTrajectory",
    "ConstrainedSolution",
    "ILQTSettings",
    "ILQTSolution",
    "Limits",
    "LinearSystem",
    "Plan",
    "RiccatiSolution",
    "Solution",
    "TVSolution",
    "TVSystem",
    "Trajectory",
    "Weights",
    "are",
    "baselines",
    "batch",
    "check",
    "cli",
    "constrained",
    "core",
    "decouple",
    "feedforward",
    "files",
    "formats",
    "ilqt",
    "interpolate",
    "laws",
    "metrics",
    "mjx",
    "mjx_control",
    "mjx_load",
    "mjx_models",
    "mjx_plants",
    "nonlinear",
    "paper",
    "parabolic_blend",
    "paths",
    "plan_status",
    "plants",
    "plotting",
    "prepare",
    "references",
    "rest_state",
    "segment_scale",
    "servos",
    "solve",
    "solve_constrained",
    "solve_continuous_are",
    "solve_discrete_are",
    "solve_plan",
    "solve_tv",
    "status_messages",
    "systems",
    "time_scale",
    "torque_limits",
    "tuning",
    "waypoints",
    "zoh",
]
