"""The pipeline of ``lqtjax generate``, without files: plants by name, per-axis weights, a pure
``solve_chunk`` and the metadata that describes its arrays.

``make_solver(plant, weights, dt, ...)`` returns ``solve_chunk(refs (b, N+1, p)) -> dict`` of
NumPy arrays per reference (``x, u, y, h, f, cost, status``), and ``shared()`` the arrays common
to the batch (``G``). A batch engine can call ``solve_chunk`` on any split of the references: the
gains are computed once per (plant, weights) and the references do not interact.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

PLANTS = ("double", "triple", "hydraulic")


class Plant(NamedTuple):
    """A plant for the command line.

    Attributes:
        name: ``"double"``, ``"triple"``, ``"hydraulic"`` or the ``.npz`` path.
        system: the ``LinearSystem``.
        states: ``n`` state names (ordering of ``x`` and ``h``).
        inputs: ``m`` input names (ordering of ``u`` and ``f``).
        units: units of ``t``, the outputs, states and inputs.
    """

    name: str
    system: object
    states: list[str]
    inputs: list[str]
    units: dict


def _chain_units(unit: str, k: int, axes, names) -> dict:
    per = [unit, f"{unit}/s", f"{unit}/s^2"][:k]
    return {name: per[i // len(axes)] for i, name in enumerate(names)}


def plant(spec: str, axes: Sequence[str], unit: str = "m") -> Plant:
    """The plant named by ``--plant`` for ``p = len(axes)`` outputs.

    Args:
        spec: ``"double"`` (double integrator per axis, input acceleration), ``"triple"``
            (triple integrator per axis, input jerk: continuous acceleration), ``"hydraulic"``
            (the §6 servo (7)-(9) per axis, input valve command), or a path to an ``.npz`` with
            ``A, B, D`` (or ``C``); its states and inputs are named ``x0, ...``, ``u0, ...``.
        axes: the output names.
        unit: the unit of the positions (the reference), e.g. ``"m"`` or ``"rad"``.

    Raises:
        ValueError: an unknown name, or a file whose shapes do not fit ``p``.
    """
    from lqtjax.files import formats
    from lqtjax.plants import systems

    axes, p = list(axes), len(axes)
    if spec in ("double", "triple", "hydraulic"):
        build = {"double": systems.double_integrator, "triple": systems.triple_integrator,
                 "hydraulic": systems.hydraulic_axes}[spec]
        system = build(p)
        k = system.n_states // p
        states = systems.state_names(system, axes, k)
        units = {"t": "s", "position": unit, "velocity": f"{unit}/s",
                 "acceleration": f"{unit}/s^2", **_chain_units(unit, k, axes, states)}
        if spec == "hydraulic":
            inputs = [f"v_{a}" for a in axes]
            iu = f"valve units (K = {systems.SERVO_K} {unit}/s per unit)"
        else:
            inputs = [f"u_{a}" for a in axes]
            iu = f"{unit}/s^2" if spec == "double" else f"{unit}/s^3"
        units.update(dict.fromkeys(inputs, iu))
        return Plant(spec, system, states, inputs, units)
    if not str(spec).endswith(".npz"):
        raise ValueError(f"--plant {spec}: expected one of {PLANTS} or a path to an .npz with "
                         "A, B, D")
    import jax.numpy as jnp

    A, B, D = formats.read_system(spec)
    if D.shape[0] != p:
        raise ValueError(f"--plant {spec}: D has {D.shape[0]} outputs (shape {D.shape}) but the "
                         f"reference has p = {p} coordinates {axes}")
    system = systems.LinearSystem(*(jnp.asarray(a) for a in (A, B, D)))
    states = [f"x{i}" for i in range(A.shape[0])]
    inputs = [f"u{i}" for i in range(B.shape[1])]
    units = {"t": "s", "position": unit, "velocity": f"{unit}/s",
             "acceleration": f"{unit}/s^2", "states": "as in the plant file",
             "inputs": "as in the plant file"}
    return Plant(str(spec), system, states, inputs, units)


def per_axis(text: str, count: int, option: str, *, positive: bool = False) -> np.ndarray:
    """``--q 1e4,1e4,5e3``: one number (every axis) or ``count`` numbers, comma separated.

    Returns:
        ``(count,)`` float64 (the diagonal of a weight matrix).

    Raises:
        ValueError: naming the option, what was expected and what came.
    """
    parts = [s.strip() for s in str(text).split(",")]
    try:
        values = np.array([float(s) for s in parts])
    except ValueError:
        raise ValueError(f"{option} must be a number or {count} comma-separated numbers, got "
                         f"{text!r}") from None
    if values.size not in (1, count):
        raise ValueError(f"{option} must be a number or {count} comma-separated numbers (one per "
                         f"{'input' if option == '--p' else 'output'}), got {values.size}: "
                         f"{text!r}")
    bad = ~np.isfinite(values) | ((values <= 0) if positive else (values < 0))
    if bad.any():
        raise ValueError(f"{option} must be finite and {'> 0' if positive else '>= 0'}, got "
                         f"{values[bad][0]:g} in {text!r}")
    return np.broadcast_to(values, (count,)).astype(np.float64)


class Solver(NamedTuple):
    """``solve_chunk(refs (b, N+1, p), x0=None, given=None) -> dict`` and ``shared() -> dict``."""

    solve_chunk: object
    shared: object


DEVIATION_SHARE = 0.05  # default --max-deviation: this share of each path's extent


def make_solver(plant: Plant, weights, dt: float, *, method: str = "continuous",
                horizon: str = "finite", dtype=np.float32, limits=None,
                max_deviation: float | None = None) -> Solver:
    """A pure chunk solver for ``plant`` under ``weights``.

    ``solve_chunk(refs, x0=None)``: ``refs (b, N+1, p)``, ``x0 (b, n)`` or None (at rest on
    each ``refs[:, 0]``: ``x0 = pinv(D) r_0``). Returns NumPy arrays ``x (b, N+1, n)``,
    ``u (b, N+1, m)``, ``y (b, N+1, p)``, ``h (b, N+1, n)``, ``f = u - G x (b, N+1, m)``,
    ``cost (b,)``, ``status (b,)`` and ``du (b, N+1, m)``, the control rate ``u'`` at the
    samples (:func:`lqtjax.paths.trajectory.from_solution`: with ``x`` and ``u`` it gives position,
    velocity and acceleration at any time). ``shared()``: ``{"G": (N+1, m, n),
    "t": (N+1,)}`` for the grid of the last chunk solved.

    With ``limits`` (:class:`lqtjax.constrained.Limits`; ``method="discrete"``, finite horizon)
    the chunk is solved under those hard limits by :func:`lqtjax.solve_constrained`: ``x, u, y``
    are the constrained solution, ``f = u - G x`` with the unconstrained gain ``G`` (the law
    ``u_k = G_k x_k + f_k`` reproduces the constrained trajectory), ``h`` and ``du`` are zeros,
    ``cost`` is ``J_d`` of the constrained solution, and ``feasible (b,)``, ``reason (b,)``
    (:func:`lqtjax.constrained.verdict`), ``violation (b,)``, ``iterations (b,)``,
    ``deviation (b,)`` (the larger of the largest distance of ``y`` to the polyline through
    the reference samples, :func:`lqtjax.constrained.path_deviation`, and the distance of the
    last sample ``y_N`` from the last reference point ``r_N``: a limited path that lags behind
    its timing ends short of its last waypoint) and ``max_deviation (b,)`` (its bound:
    ``max_deviation``, default ``DEVIATION_SHARE`` of the path's extent, the largest range of
    one axis) come with it (``status`` is the constrained solver's). ``given = (solution,
    deviation (b,), bound (b,))``: a constrained solve of ``refs`` done already (``lqtjax
    generate --time-scale``: :func:`lqtjax.constrained.segment_scale`, whose deviation is to
    the waypoints' own polyline), used instead of solving again.
    """
    import jax.numpy as jnp

    import lqtjax as lqt
    from lqtjax.paths import trajectory as interpolate

    system = lqt.LinearSystem(*(jnp.asarray(a, dtype) for a in plant.system))
    memo = {}

    if limits is not None and (method != "discrete" or horizon != "finite"):
        raise ValueError(f"hard limits need method='discrete' and horizon='finite', got "
                         f"method={method!r}, horizon={horizon!r}")

    def solve_limited(refs, x0, given=None) -> dict:
        sol = lqt.solve(system, weights, refs, dt, x0, method=method, horizon=horizon,
                        outputs=("G",))
        con = lqt.solve_constrained(system, weights, refs, dt, limits, x0) if given is None \
            else given[0]
        G = np.asarray(sol.G)
        memo.update(t=np.asarray(sol.t), G=G)
        x, u, y = (np.asarray(a) for a in (con.x, con.u, con.y))
        e = np.asarray(refs) - y
        def full(a, k):  # a weight given as a scalar, a diagonal or a matrix
            a = np.asarray(a, np.float64)
            return a * np.eye(k) if a.ndim == 0 else np.diag(a) if a.ndim == 1 else a

        p_, m_ = e.shape[-1], u.shape[-1]
        Q, P, S = full(weights.Q, p_), full(weights.P, m_), full(weights.S, p_)
        cost = 0.5 * np.einsum("bi,ij,bj->b", e[:, -1], S, e[:, -1]) + 0.5 * dt * (
            np.einsum("bki,ij,bkj->b", e[:, :-1], Q, e[:, :-1])
            + np.einsum("bki,ij,bkj->b", u[:, :-1], P, u[:, :-1]))
        if given is None:
            # a path that lags and ends short of its last point stays near the polyline: its
            # end's distance to the last reference point counts as deviation too
            dev = np.maximum(np.asarray(lqt.constrained.path_deviation(con.y, refs)),
                             np.linalg.norm(y[:, -1] - np.asarray(refs)[:, -1], axis=-1))
            extent = np.max(np.ptp(np.asarray(refs), axis=1), axis=-1)
            bound = (DEVIATION_SHARE * extent if max_deviation is None
                     else np.full(dev.shape, max_deviation)).astype(dev.dtype)
        else:
            dev, bound = (np.asarray(a) for a in given[1:])
        ok, reason = lqt.constrained.verdict(con.status, con.violation, dev, bound)
        return {"x": x, "u": u, "y": y, "h": np.zeros_like(x), "cost": cost,
                "status": np.asarray(con.status), "f": u - np.einsum("kmn,bkn->bkm", G, x),
                "du": np.zeros_like(u), "feasible": np.asarray(ok),
                "reason": np.asarray(reason), "violation": np.asarray(con.violation),
                "iterations": np.asarray(con.iterations), "deviation": dev,
                "max_deviation": bound}

    def solve_chunk(refs, x0=None, given=None) -> dict:
        refs = jnp.asarray(refs, dtype)
        x0 = lqt.rest_state(system, refs[:, 0]) if x0 is None else jnp.asarray(x0, dtype)
        if limits is not None:
            return solve_limited(refs, x0, given)
        sol = lqt.solve(system, weights, refs, dt, x0, method=method, horizon=horizon,
                        outputs=("x", "u", "y", "h", "G", "R", "cost"))
        memo.update(t=np.asarray(sol.t), G=np.asarray(sol.G), R=np.asarray(sol.R))
        out = {k: np.asarray(getattr(sol, k)) for k in ("x", "u", "y", "h", "cost", "status")}
        out["f"] = np.asarray(lqt.feedforward(sol))
        traj = interpolate.from_solution(sol, system, weights, refs, method=method)
        out["du"] = np.asarray(traj.du)
        return out

    def shared() -> dict:
        return {k: memo[k] for k in ("t", "G")}

    return Solver(solve_chunk, shared)


def metadata(plant: Plant, axes, *, dt: float, method: str, horizon: str, weights: dict,
             n_samples: int, source: dict, dtype: str, extra: dict | None = None) -> dict:
    """What a reader needs to use the arrays: orderings, units, grid, solver and provenance."""
    from lqtjax import __version__

    return {
        "lqtjax_version": __version__,
        "plant": plant.name,
        "axes": list(axes),
        "states": plant.states,
        "inputs": plant.inputs,
        "units": plant.units,
        "dt": dt,
        "samples": n_samples,
        "t_end": dt * (n_samples - 1),
        "method": method,
        "horizon": horizon,
        "weights": {k: np.asarray(v).tolist() for k, v in weights.items()},
        "dtype": dtype,
        "input": source,
        "control_law": "u_k = G_k x_k + f_k (f = u - G x: the feedforward)",
        "x0": "at rest on each path's first point (x0 = pinv(D) r_0) unless the input gives x0",
        "padding": ("paths shorter than the longest hold their last point to the end; mask[b, k] "
                    "is True on path b's own samples (k < length[b]); every path is solved over "
                    "the padded length"),
        **(extra or {}),
    }

