"""The nonlinear tracking problems shared by tests/core/test_ilqt.py and test_ilqt_limits.py: the
pendulum and the 2-link arm over N = 30 steps of 50 ms, and the relative error they use.

``PEND`` and ``ARM`` are module-level step functions: the compiled solve is keyed on the
function, so both test files reuse one compile of each."""

import numpy as np

import lqtjax as lqt

DT, N = 0.05, 30
PEND = lqt.nonlinear.pendulum(DT)
ARM = lqt.nonlinear.two_link_arm(DT)


def rel(a, b):
    """``max|a - b| / max|b|``."""
    return np.abs(np.asarray(a) - b).max() / np.abs(b).max()


def pendulum_problem(amplitude=2.0):
    """Weights, a swing of ``amplitude`` rad and back as ``r (N+1, 2)``, and ``x0 = 0``."""
    t = np.linspace(0, 1, N + 1)
    r = np.stack([amplitude * np.sin(np.pi * t), amplitude * np.pi * np.cos(np.pi * t)], -1)
    return lqt.Weights(Q=np.diag([10.0, 0.1]), P=0.01, S=np.diag([100.0, 1.0])), r, np.zeros(2)


def arm_problem():
    """Weights, a joint-space ramp ``r (N+1, 4)`` and its start as ``x0``."""
    t = np.linspace(0, 1, N + 1)[:, None]
    q = np.array([-np.pi / 2, 0.0]) + t * np.array([1.8, 1.2])
    r = np.concatenate([q, np.broadcast_to([1.8, 1.2], q.shape)], -1)
    return (lqt.Weights(Q=np.diag([100.0, 100.0, 0.1, 0.1]), P=0.01,
                        S=np.diag([1000.0, 1000.0, 1.0, 1.0])), r, r[0].copy())
