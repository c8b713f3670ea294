"""``lqtjax generate --time-scale [S_MAX]``: each path slowed, per waypoint segment, to its
smallest feasible timing under the limits (:func:`lqtjax.constrained.segment_scale`).

Each segment between two knots of a path (its waypoints, and the ends of its dwells) gets a
factor ``1 <= s_i <= S_MAX``; the retimed waypoints are sampled on the run's one ``dt`` grid,
over a horizon long enough for the longest path at ``S_MAX`` (then ``--hold`` and the settle
window of ``--end rest``), and every path rests on its last waypoint from its retimed end. So
the outputs keep one time grid ``t`` shared by the batch; a path shorter than the longest holds
at rest to the end (``mask``/``length`` as without time scaling). Per path the factors
(``time_scale``), the retimed knot times (``waypoint_times``), the ``duration`` and whether it
was slowed (``slowed``) go into ``trajectories.npz``, the per-path JSON exports,
``metadata.json`` and the summary. Paths of fewer knots are padded (factor 1, the last time
repeated); ``segments[b]`` says how many are path ``b``'s own.

The batch is solved in one piece (``--chunk-size`` or a batch beyond ``--max-memory`` is
refused): the search runs ``steps + rounds + 2`` constrained solves per path.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from lqtjax.cli import limits as cli_limits

__all__ = ["DEFAULT_S_MAX", "ROUNDS", "STEPS", "Timing", "check", "per_path", "samples",
           "solve", "summary"]

DEFAULT_S_MAX = 4.0  # --time-scale without a value
STEPS, ROUNDS = 6, 8  # the common-factor halvings (within S_MAX**(1/64)) and per-segment rounds


class Timing(NamedTuple):
    """The retimed batch: ``reference (B, K, p)``, ``mask (B, K)``, ``length (B,)`` (samples to
    the retimed last waypoint), the per-path ``arrays`` for the outputs and ``given`` for
    :func:`lqtjax.cli.pipeline.make_solver`'s ``solve_chunk``."""

    reference: np.ndarray
    mask: np.ndarray
    length: np.ndarray
    arrays: dict
    given: tuple


def check(args, inputs) -> None:
    """``--time-scale``: a number >= 1, with limits, on waypoints whose knot times increase
    (``ValueError`` naming the option, the path and the value)."""
    s = args.time_scale
    if not (math.isfinite(s) and s >= 1):
        raise ValueError(f"--time-scale S_MAX (the largest slow-down factor) must be a number "
                         f">= 1, got {s:g}")
    if not cli_limits.given(args):
        raise ValueError("--time-scale slows paths until they keep their limits: give "
                         "--vmax/--amax/--jmax/--umax (or a --model with limits)")
    if inputs.knots is None:
        raise ValueError(f"--time-scale retimes waypoints: --input must hold waypoints (CSV, "
                         f"JSON or NPZ with path_id, t, coordinates), got "
                         f"{inputs.source.get('format')}")
    for pid, (t, _) in zip(inputs.path_ids, inputs.knots, strict=True):
        d = np.diff(t)
        if np.any(d <= 0):  # e.g. a repeated waypoint timed by --speed
            i = int(np.argmax(d <= 0))
            raise ValueError(f"--time-scale: path {pid!r} has waypoints {i} and {i + 1} at t = "
                             f"{t[i]:g} and {t[i + 1]:g}; each segment needs a duration > 0 to "
                             "be scaled (drop the repeated waypoint)")


def samples(args, inputs, settle) -> int:
    """Samples of the retimed batch: the longest path at ``S_MAX``, ``--hold`` and the settle
    window."""
    from lqtjax.paths import waypoints

    end = max(float(t[-1]) for t, _ in inputs.knots)
    n = waypoints.steps_for(args.time_scale * end, inputs.dt)
    n += waypoints.steps_for(args.hold, inputs.dt) if args.hold > 0 else 0
    return n + (settle.steps if settle is not None else 0) + 1


def _padded(knots):
    K = max(2, *(len(t) for t, _ in knots))  # a path of one waypoint: one padding segment
    times = np.stack([np.pad(t, (0, K - len(t)), mode="edge") for t, _ in knots])
    points = np.stack([np.pad(w, ((0, K - len(w)), (0, 0)), mode="edge") for _, w in knots])
    return times, points, np.array([len(t) - 1 for t, _ in knots])


def solve(args, inputs, plant, weights, hard, dtype, n_samples: int) -> Timing:
    """Run :func:`lqtjax.constrained.segment_scale` on the batch's knots over ``n_samples``."""
    import jax.numpy as jnp

    import lqtjax as lqt
    from lqtjax.cli.pipeline import DEVIATION_SHARE

    times, points, segments = _padded(inputs.knots)
    extent = np.max(np.ptp(points, axis=1), axis=-1)  # as the pipeline's bound: per path
    bound = (DEVIATION_SHARE * extent if args.max_deviation is None
             else np.full(extent.shape, args.max_deviation))
    system = lqt.LinearSystem(*(jnp.asarray(a, dtype) for a in plant.system))
    res = lqt.constrained.segment_scale(
        system, weights, jnp.asarray(points, dtype), times, inputs.dt, hard,
        n_steps=n_samples - 1, max_deviation=jnp.asarray(bound, dtype),
        s_max=float(args.time_scale), steps=STEPS, rounds=ROUNDS)
    length = np.asarray(res.end) + 1
    mask = np.arange(n_samples)[None, :] < length[:, None]
    factors = np.asarray(res.factors, np.float64)
    arrays = {"time_scale": factors, "waypoint_times": np.asarray(res.times, np.float64),
              "duration": np.asarray(res.duration, np.float64), "segments": segments,
              "slowed": np.any(factors > 1.0, axis=-1),
              "time_scale_common": np.asarray(res.common, np.float64)}
    given = (res.solution, np.asarray(res.deviation), bound.astype(np.dtype(dtype)))
    return Timing(np.asarray(res.reference, np.float64), mask, length, arrays, given)


def per_path(arrays: dict, b: int) -> dict:
    """Path ``b``'s factors, retimed knot times and duration (its JSON export); nothing
    without ``--time-scale``."""
    if "time_scale" not in arrays:
        return {}
    k = int(arrays["segments"][b])
    return {"time_scale": arrays["time_scale"][b, :k].tolist(),
            "waypoint_times": arrays["waypoint_times"][b, :k + 1].tolist(),
            "duration": float(arrays["duration"][b]), "slowed": bool(arrays["slowed"][b])}


def summary(args, arrays: dict, path_ids) -> dict:
    """The time scaling's part of the summary and of ``metadata.json``."""
    each = [per_path(arrays, b) for b in range(len(path_ids))]
    return {"time_scale": {
        "max_factor": float(args.time_scale), "per": "waypoint segment",
        "factors": {pid: e["time_scale"] for pid, e in zip(path_ids, each, strict=True)},
        "waypoint_times": {pid: e["waypoint_times"] for pid, e in zip(path_ids, each,
                                                                      strict=True)},
        "duration": {pid: e["duration"] for pid, e in zip(path_ids, each, strict=True)},
        "one_factor_per_path": dict(zip(path_ids, arrays["time_scale_common"].tolist(),
                                        strict=True)),
        "slowed_paths": [pid for pid, e in zip(path_ids, each, strict=True) if e["slowed"]]}}
