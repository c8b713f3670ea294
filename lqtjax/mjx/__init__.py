"""MuJoCo MJX: the only subpackage that imports ``mujoco``.

:mod:`~lqtjax.mjx.load` -- models (built-in, MJCF, URDF) and the limits read from them;
:mod:`~lqtjax.mjx.models` -- the built-in arms and their references; :mod:`~lqtjax.mjx.plants`
-- the plant protocol, the computed-torque and hydraulic arms, and :func:`rollout`;
:mod:`~lqtjax.mjx.control` -- the paper's laws as sampled controllers of those plants;
:mod:`~lqtjax.mjx.torque_limits` -- hard joint-torque limits through inverse dynamics along the
plan (the constrained solver with per-step boxes); :mod:`~lqtjax.mjx.ilqt` -- an arm driven by
joint torques as a step function for ``lqt.ilqt`` (``mjx.step``), and its warm start by inverse
dynamics of the computed-torque plan; the hydraulic arm with its load pressures likewise, warm
started by a §6 law's rollout.

May import: :mod:`lqtjax.core`, :mod:`lqtjax.plants`, :mod:`lqtjax.paths`,
:mod:`lqtjax.constrained`, :mod:`lqtjax.laws`. Submodules load on first attribute access, so
``import lqtjax.mjx`` alone does not import mujoco.
"""

import importlib

_SUBMODULES = ("control", "ilqt", "load", "models", "plants", "torque_limits")


def __getattr__(name):
    if name in _SUBMODULES:
        return importlib.import_module(f"lqtjax.mjx.{name}")
    raise AttributeError(f"module 'lqtjax.mjx' has no attribute {name!r}")


__all__ = list(_SUBMODULES)
