"""Peer solvers of the benchmark problem for ``bench_solve.py``; each one optional.

The problem (the same for every peer): a double integrator per axis, ``y = position``, tracking a
sampled reference ``r (N+1, p)`` with weights ``q`` on the position error and ``p`` on the
control, no terminal weight, ``x0`` at rest on ``r_0``. Each peer is given that problem in its
own terms and solved on its own; the caller compares its ``u`` with lqtjax's:

- ``lqrax`` (``lqrax.LQR``, continuous time, fixed-step RK4): state weight ``D'QD`` and the
  reference lifted to the state, ``a = pinv(D) r`` (so ``(x-a)'D'QD(x-a) = e'Qe``); ``vmap`` over
  the batch. Compare with ``method="continuous"``.
- ``trajax`` (``trajax.tvlqr.tvlqr`` + ``rollout``, discrete time): the sampled problem of
  ``method="discrete"``, ``J_d = dt/2 sum_{k<N} (e_k'Qe_k + u_k'Pu_k)``, as trajax's quadratic
  cost with linear terms: ``Q_k = dt D'QD``, ``q_k = -dt D'Q r_k``, ``R_k = dt P``, ``Q_N = 0``,
  ``q_N = 0`` (the constant ``r'Qr`` dropped), the exact ZOH ``(Ad, Bd)``; ``vmap``.
- ``drake`` (``FiniteHorizonLinearQuadraticRegulator``, continuous time, one reference): its
  ``xd`` is ``pinv(D) r`` as a first-order hold (r linear between samples, as lqtjax's
  continuous method). It returns gains ``K(t)`` and the affine term ``k0(t)`` (no trajectory):
  compared are the gains and the policy ``u = -K x - k0`` on lqtjax's optimal ``x``.
- ``scipy``: ``solve_ivp`` (``experiments/scipy_lqt.py``), continuous, one reference at a time.

Every ``run_*`` takes a :class:`Problem` (float64 NumPy arrays) and returns a dict with ``u``
``(B', N+1 or N, m)``, timings and notes; a peer that cannot be imported raises ``ImportError``.
"""

from __future__ import annotations

import importlib.metadata
import statistics
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

PEERS = ("lqrax", "trajax", "drake", "scipy")
DISTRIBUTIONS = {"lqrax": "lqrax", "trajax": "trajax", "drake": "drake", "scipy": "scipy"}
MODULES = {"lqrax": "lqrax", "trajax": "trajax.tvlqr", "drake": "pydrake", "scipy": "scipy"}
PROBLEM = {"lqrax": "continuous", "trajax": "discrete", "drake": "continuous",
           "scipy": "continuous"}


class Problem(NamedTuple):
    """The benchmark problem in float64 NumPy arrays (the batch of references first)."""

    A: np.ndarray  # (n, n)
    B: np.ndarray  # (n, m)
    D: np.ndarray  # (p, n)
    q: float
    p: float
    dt: float
    ref: np.ndarray  # (B, N+1, p)
    x0: np.ndarray  # (B, n)

    @property
    def n_steps(self) -> int:
        return self.ref.shape[1] - 1

    def take(self, k: int) -> Problem:
        """The first ``k`` references."""
        return self._replace(ref=self.ref[:k], x0=self.x0[:k])


def version(name: str) -> str | None:
    try:
        return importlib.metadata.version(DISTRIBUTIONS[name])
    except importlib.metadata.PackageNotFoundError:
        return None


def importable(name: str) -> tuple[bool, str]:
    """Whether peer ``name`` imports; ``(False, why)`` if not."""
    try:
        importlib.import_module(MODULES[name])
    except Exception as err:  # an ImportError, or a broken install
        return False, f"{type(err).__name__}: {err}"
    if name == "trajax":  # PyPI's 'trajax' is an unrelated MPPI library (Python >= 3.13)
        try:
            from trajax.tvlqr import rollout, tvlqr  # noqa: F401
        except ImportError as err:
            return False, f"not google/trajax ({err})"
    return True, ""


def _timed_jax(fn, args, repeats):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - start)
    run = statistics.median(runs)
    return out, run, max(first - run, 0.0)


# ----------------------------------------------------------------------------- lqrax


def _lqrax_solver(prob: Problem, dt: float, n_steps: int):
    from lqrax import LQR

    A, B = jnp.asarray(prob.A), jnp.asarray(prob.B)
    n, m = prob.B.shape

    class Plant(LQR):  # lqrax's LQR asks for the dynamics as a method
        def dyn(self, xt, ut):
            return A @ xt + B @ ut

    # Q is singular (no weight on velocity); LQR.__init__ stores inv(Q), which solve never uses
    solver = Plant(dt, n, m, jnp.asarray(prob.q * prob.D.T @ prob.D), jnp.asarray(
        prob.p * np.eye(m)))
    A_traj = jnp.broadcast_to(A, (n_steps, n, n))
    B_traj = jnp.broadcast_to(B, (n_steps, n, m))
    lift = jnp.asarray(np.linalg.pinv(prob.D))  # (n, p)

    def one(x0, r):  # r (n_steps+1, p) on this solver's grid
        a = r[:-1] @ lift.T  # lqrax reads a_k on t_k, k < n_steps
        v, _ = solver.solve(x0, A_traj, B_traj, a)
        return v  # (n_steps, m): lqrax's v[k] is its control on [t_k, t_k+1)

    return jax.jit(jax.vmap(one))


def _upsample(ref: np.ndarray, factor: int) -> np.ndarray:
    """``(B, N+1, p) -> (B, factor N + 1, p)``, linear between the samples."""
    n_steps = ref.shape[1] - 1
    s = np.arange(factor * n_steps + 1) / factor
    k = np.minimum(np.floor(s).astype(int), n_steps - 1)
    w = (s - k)[None, :, None]
    return (1 - w) * ref[:, k] + w * ref[:, k + 1]


def run_lqrax(prob: Problem, repeats: int, refine: int = 10, refine_refs: int = 2) -> dict:
    """lqrax 0.0.6 ``LQR.solve`` under ``vmap``; also its u at ``dt / refine`` (a diagnostic)."""
    fn = _lqrax_solver(prob, prob.dt, prob.n_steps)
    u, run, comp = _timed_jax(fn, (jnp.asarray(prob.x0), jnp.asarray(prob.ref)), repeats)
    out = {"u": np.asarray(u), "run_s": run, "compile_s": comp, "batch": prob.ref.shape[0]}
    if refine > 1:  # is the difference lqrax's O(dt) discretisation? rerun on a finer grid
        small = prob.take(refine_refs)
        fine = _lqrax_solver(small, prob.dt / refine, refine * prob.n_steps)
        u_fine = fine(jnp.asarray(small.x0), jnp.asarray(_upsample(small.ref, refine)))
        out["u_refined"] = np.asarray(u_fine)[:, ::refine]
        out["refine"] = refine
    return out


# ----------------------------------------------------------------------------- trajax


def run_trajax(prob: Problem, repeats: int) -> dict:
    """google/trajax ``tvlqr`` + ``rollout`` under ``vmap``: the sampled (ZOH) problem."""
    from trajax.tvlqr import rollout, tvlqr

    from lqtjax.core.discretize import zoh

    n, m = prob.B.shape
    T, dt = prob.n_steps, prob.dt
    Ad, Bd = (np.asarray(a) for a in zoh(jnp.asarray(prob.A), jnp.asarray(prob.B), dt))
    Qx = prob.q * prob.D.T @ prob.D
    Qs = np.broadcast_to(dt * Qx, (T + 1, n, n)).copy()
    Qs[T] = 0.0  # no terminal weight (S = 0)
    R = np.broadcast_to(dt * prob.p * np.eye(m), (T, m, m))
    r_lin, M = np.zeros((T, m)), np.zeros((T, n, m))
    A_t, B_t, c = (np.broadcast_to(Ad, (T, n, n)), np.broadcast_to(Bd, (T, n, m)),
                   np.zeros((T, n)))
    DQ = prob.q * prob.D.T  # D'Q (n, p)
    consts = tuple(jnp.asarray(a) for a in (Qs, R, r_lin, M, A_t, B_t, c))

    def one(x0, r):
        Qs, R, r_lin, M, A_t, B_t, c = consts
        qv = (-dt * r @ DQ.T).at[T].set(0.0)  # (T+1, n), linear term of dt/2 e'Qe
        K, k, _, _ = tvlqr(Qs, qv, R, r_lin, M, A_t, B_t, c)
        _, U = rollout(K, k, x0, A_t, B_t, c)
        return U  # (T, m)

    fn = jax.jit(jax.vmap(one))
    u, run, comp = _timed_jax(fn, (jnp.asarray(prob.x0), jnp.asarray(prob.ref)), repeats)
    return {"u": np.asarray(u), "run_s": run, "compile_s": comp, "batch": prob.ref.shape[0]}


# ----------------------------------------------------------------------------- drake


def run_drake(prob: Problem, repeats: int, x_lqtjax: np.ndarray) -> dict:
    """Drake ``FiniteHorizonLinearQuadraticRegulator`` on the first reference (default options).

    Timed: the call with ``xd`` (gains and affine term) and the call without (gains alone).
    ``x_lqtjax (N+1, n)``: lqtjax's optimal state, on which Drake's policy is evaluated.
    """
    from pydrake.systems.controllers import (
        FiniteHorizonLinearQuadraticRegulator,
        FiniteHorizonLinearQuadraticRegulatorOptions,
    )
    from pydrake.systems.primitives import LinearSystem
    from pydrake.trajectories import PiecewisePolynomial

    n, m = prob.B.shape
    plant = LinearSystem(prob.A, prob.B, np.eye(n), np.zeros((n, m)))
    context = plant.CreateDefaultContext()
    plant.get_input_port().FixValue(context, np.zeros(m))
    t = prob.dt * np.arange(prob.n_steps + 1)
    Qx, Ru = prob.q * prob.D.T @ prob.D, prob.p * np.eye(m)
    xd = prob.ref[0] @ np.linalg.pinv(prob.D).T  # (N+1, n)

    def call(track):
        opts = FiniteHorizonLinearQuadraticRegulatorOptions()
        opts.Qf = np.zeros((n, n))
        if track:
            opts.xd = PiecewisePolynomial.FirstOrderHold(t, xd.T)
        return FiniteHorizonLinearQuadraticRegulator(plant, context, 0.0, float(t[-1]), Qx, Ru,
                                                     opts)

    times = {}
    for track in (False, True):
        runs = []
        for _ in range(max(repeats, 1)):
            start = time.perf_counter()
            res = call(track)
            runs.append(time.perf_counter() - start)
        times[track] = statistics.median(runs)
    K = np.stack([res.K.value(s) for s in t])  # (N+1, m, n), u = u0 - K (x - x0) - k0
    k0 = np.stack([res.k0.value(s)[:, 0] for s in t])
    u0 = np.stack([res.u0.value(s)[:, 0] for s in t])
    xn = np.stack([res.x0.value(s)[:, 0] for s in t])
    u = u0 - np.einsum("kmn,kn->km", K, x_lqtjax - xn) - k0
    return {"u": u[None], "G": -K, "run_s": times[True], "gains_only_s": times[False],
            "compile_s": 0.0, "batch": 1}


# ----------------------------------------------------------------------------- scipy


def run_scipy(prob: Problem) -> dict:
    """``solve_ivp`` of (15)-(19), one reference at a time (``experiments/scipy_lqt.py``)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import scipy_lqt

    dof = prob.D.shape[0]
    Qm, Pm, Sm = prob.q * np.eye(dof), prob.p * np.eye(prob.B.shape[1]), np.zeros((dof, dof))
    start = time.perf_counter()
    us = [scipy_lqt.solve_one(prob.A, prob.B, prob.D, Qm, Pm, Sm, prob.ref[i], prob.dt,
                              prob.x0[i])[2] for i in range(prob.ref.shape[0])]
    return {"u": np.stack(us), "run_s": time.perf_counter() - start, "compile_s": 0.0,
            "batch": prob.ref.shape[0]}


def rel_u_error(u_peer: np.ndarray, u_ref: np.ndarray) -> float:
    """``max |u_peer - u_ref| / max |u_ref|`` over the samples both have (k < N)."""
    k = min(u_peer.shape[-2], u_ref.shape[-2])
    u_ref = u_ref[..., :k, :]
    return float(np.abs(u_peer[..., :k, :] - u_ref).max() / np.abs(u_ref).max())
