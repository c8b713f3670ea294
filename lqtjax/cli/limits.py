"""``lqtjax generate``'s hard limits: the options as :class:`lqtjax.constrained.Limits`, the
per-path verdict in the summary, and the report of the paths that are not feasible."""

from __future__ import annotations

import math
import sys

import numpy as np

from lqtjax.cli.pipeline import DEVIATION_SHARE

__all__ = ["DEVIATION_SHARE", "EXIT_NOT_FEASIBLE", "LIMIT_OPTIONS", "check_options", "counts",
           "from_args", "given", "line", "remedy", "report", "report_not_feasible", "summary"]

LIMIT_OPTIONS = ("vmax", "amax", "jmax", "umax")
EXIT_NOT_FEASIBLE = 3  # some paths are not feasible under the limits (files written, marked)


def given(args) -> dict:
    """The limit options ``args`` sets (``--vmax`` ...; given or read from ``--model``)."""
    return {k: getattr(args, k) for k in LIMIT_OPTIONS if getattr(args, k) is not None}


def from_args(args, plant, p: int, m: int, dtype, dt: float | None = None):
    """``--vmax/--amax/--jmax`` (per output axis) and ``--umax`` (per input) as hard limits.

    With ``--jmax`` and ``dt``, ``--vmax`` is tightened by ``jmax dt^2 / 8`` so that the
    velocity keeps its limit between the samples too (the ZOH trajectory; see
    :func:`lqtjax.constrained.derivative_limits`)."""
    options = given(args)
    if not options:
        return None
    import jax.numpy as jnp

    import lqtjax as lqt
    from lqtjax.cli.pipeline import per_axis

    if args.method != "discrete" or args.horizon != "finite":
        raise ValueError(f"--{next(iter(options))}: hard limits are solved for --method discrete "
                         f"and --horizon finite, got --method {args.method} --horizon "
                         f"{args.horizon}")
    bounds = {k: per_axis(v, m if k == "umax" else p, f"--{k}", positive=True)
              for k, v in options.items()}
    system = lqt.LinearSystem(*(jnp.asarray(a, dtype) for a in plant.system))
    between = {"dt": dt} if dt is not None and "jmax" in bounds and "vmax" in bounds else {}
    return lqt.constrained.derivative_limits(system, **bounds, **between)


def check_options(args) -> None:
    """``--max-deviation``: positive, and only with limits (ValueError otherwise)."""
    if args.max_deviation is not None and not (math.isfinite(args.max_deviation)
                                               and args.max_deviation > 0):
        raise ValueError(f"--max-deviation must be a positive number, got {args.max_deviation}")
    if args.max_deviation is not None and not any(getattr(args, k) for k in LIMIT_OPTIONS):
        raise ValueError("--max-deviation applies to runs with limits (--vmax/--amax/--jmax/"
                         "--umax); none was given")


def summary(args, res, path_ids) -> dict:
    """The limits applied and, per path, the verdict, violation, deviation and its bound."""
    import lqtjax as lqt

    names = lqt.constrained.VERDICT_NAMES
    bad = np.flatnonzero(~res["feasible"])
    return {
        "limits": {k: getattr(args, k) for k in LIMIT_OPTIONS if getattr(args, k)},
        "not_feasible": {path_ids[i]: names[int(res["reason"][i])] for i in bad},
        "infeasible_paths": [path_ids[i] for i in bad],
        "max_violation": float(res["violation"].max()),
        "max_deviation_bound": (args.max_deviation if args.max_deviation is not None else
                                f"{DEVIATION_SHARE:g} of each path's extent"),
        "deviation": {path_ids[i]: float(d) for i, d in enumerate(res["deviation"])},
        "admm_iterations_max": int(res["iterations"].max()),
        "paths_with_limits": counts(res), "limits_line": line(args, res),
    }


def counts(res) -> dict:
    """How many paths are feasible, were slowed (``--time-scale``), deviate beyond the bound,
    or failed otherwise (bounds violated, not converged, infeasible)."""
    import lqtjax as lqt

    feasible, reason = np.asarray(res["feasible"]), np.asarray(res["reason"])
    deviate = reason == lqt.constrained.DEVIATES
    slowed = np.asarray(res["slowed"]) if "slowed" in res else np.zeros(feasible.shape, bool)
    return {"paths": int(feasible.size), "feasible": int(feasible.sum()),
            "slowed": int(slowed.sum()), "deviate": int(deviate.sum()),
            "failed": int((~feasible & ~deviate).sum())}


def remedy(args) -> str:
    """How to make the paths that are not feasible feasible."""
    ts = getattr(args, "time_scale", None)
    if ts is None:
        return ("add --time-scale to slow each path's segments until it is feasible, or slow "
                "their timing yourself (waypoint t further apart, or a lower --speed), relax "
                "the limits or raise --max-deviation")
    return (f"raise --time-scale (the largest factor, now {ts:g}), relax the limits or raise "
            "--max-deviation")


def line(args, res) -> str:
    """The one-line account of a run with limits (summary ``limits_line`` and stderr)."""
    c = counts(res)
    text = (f"{c['paths']} paths with limits: {c['feasible']} feasible, {c['slowed']} slowed "
            f"(--time-scale), {c['deviate']} deviate beyond the deviation bound, "
            f"{c['failed']} failed (bounds, convergence or infeasible)")
    return text if c["feasible"] == c["paths"] else f"{text}; to fix: {remedy(args)}"


def report(args, res) -> None:
    """:func:`line` on stderr."""
    print(f"lqtjax generate: {line(args, res)}", file=sys.stderr)


def report_not_feasible(res, path_ids, args) -> None:
    """One line on stderr: how many paths are not feasible, why, which, and how to fix it."""
    import lqtjax as lqt

    bad = np.flatnonzero(~res["feasible"])
    why = sorted({lqt.constrained.VERDICT_NAMES[int(res["reason"][i])] for i in bad})
    print(f"lqtjax generate: {len(bad)} of {len(res['feasible'])} paths not feasible "
          f"({', '.join(why)}): {', '.join(path_ids[i] for i in bad[:10])}"
          f"{' ...' if len(bad) > 10 else ''}; their files are written and marked in the "
          f"summary (not_feasible); to fix: {remedy(args)}", file=sys.stderr)
