"""``lqtjax generate --end rest`` (the default): every path's trajectory ends at rest on its
last waypoint.

Each path's reference holds its last waypoint for a *settle window* after the longest path
(and ``--hold``) ends: ``15 / sigma`` seconds, ``sigma`` the slowest decay rate of the
infinite-horizon closed loop of the plant under the weights, or ``--settle-window``. All paths
are solved over that common horizon (one compile), and each path's exports stop at the first
sample from which it stays at rest to the end of the window (:mod:`lqtjax.paths.settle`):

* position within ``1e-3 L`` of the last waypoint (``L``: the largest ``max - min`` over the axes
  of the path's waypoints), speed within ``1e-3 L/s``, acceleration within ``1e-2 L/s^2``, on
  every axis;
* ``--plant triple`` also the jerk (its input) within ``1e-1 L/s^3``: every state derivative;
* ``--plant double``: speed and acceleration are every state derivative;
* ``--plant hydraulic``: its states ``q, q', q''`` at rest (position, speed, acceleration); the
  jerk ``q''' = omega_h^2 (K v - q') - 2 zeta omega_h q''`` is not checked: it follows the valve
  command through ``omega_h^2``, 2500/s^2, and would ask 25 times more of the speed;
* a plant file: position, speed and acceleration of the output (the ROS export's columns).

``settle_time`` is the time from the path's arrival at its last waypoint (the first sample
from which its reference stays there: the last waypoint's time stamp, or where a dense
reference stops moving) to that first sample at rest; a path at rest before its own end (a
dwell or hold at the end) is still exported to its end. A path that is not at rest by the end
of the window is exported to the window's end, with a warning.

``--end moving`` keeps the earlier behaviour, number for number: no window, and the exports
stop at each path's last waypoint, moving.
"""

from __future__ import annotations

import math
import sys
from typing import NamedTuple

import numpy as np

ENDS = ("rest", "moving")
ORDERS = {"double": 2, "triple": 3, "hydraulic": 2}  # derivatives of y checked; else 2
NAMES = ("position", "speed", "acceleration", "jerk")
MAX_WARNINGS = 20  # on stderr; the summary lists every path that is not at rest


class Plan(NamedTuple):
    """The settle window: ``window`` seconds, ``steps`` samples, and where it came from."""

    window: float
    steps: int
    source: str


def check_options(args) -> None:
    w = args.settle_window
    if w is not None and not (math.isfinite(w) and w > 0):
        raise ValueError(f"--settle-window must be a finite number > 0 [s], got {w}")
    if w is not None and args.end != "rest":
        raise ValueError(f"--settle-window {w:g}: needs --end rest, got --end {args.end}")


def plan(args, plant, weights: dict, dt: float) -> Plan | None:
    """The window of ``--end rest`` (None for ``--end moving``)."""
    from lqtjax.paths import settle, waypoints

    if args.end != "rest":
        return None
    if args.settle_window is not None:
        window, source = float(args.settle_window), "--settle-window"
    else:
        sigma = settle.slowest_decay(plant.system, weights["q"], weights["p"])
        window = settle.settle_window(plant.system, weights["q"], weights["p"])
        source = (f"{settle.SETTLE_FACTOR:g} / sigma, sigma = {sigma:.6g} 1/s (the slowest "
                  "closed-loop decay rate)" if window < settle.MAX_WINDOW else
                  f"at most {settle.MAX_WINDOW:g} s (sigma = {sigma:.6g} 1/s)")
    return Plan(window, waypoints.steps_for(window, dt), source)


def extend(inputs, steps: int):
    """``inputs`` with each reference holding its last sample ``steps`` samples longer."""
    from lqtjax.paths import settle

    ref = inputs.reference
    flat = settle.hold_last(ref.reshape(-1, *ref.shape[-2:]), steps)
    mask = np.concatenate([inputs.mask, np.zeros((*inputs.mask.shape[:-1], steps), bool)], -1)
    return inputs._replace(reference=flat.reshape(*ref.shape[:-2], *flat.shape[-2:]), mask=mask)


def settings(rest: Plan | None, plant) -> dict:
    """The metadata of the end (hashed into a chunked run's digest: a change is a new run)."""
    from lqtjax.paths import settle

    if rest is None:
        return {"end": "moving"}
    order = ORDERS.get(plant.name, 2)
    return {"end": "rest", "padding": (
        f"every path holds its last waypoint to the end, a settle window of {rest.window:g} s "
        "after the longest path (and --hold) ends; length[b] counts path b's samples up to the "
        "first from which it stays at rest (its exports stop there), path_length[b] those up to "
        "its last waypoint; mask[b, k] is k < length[b]; every path is solved over the padded "
        "length"), "settle": {
        "window": rest.window, "window_samples": rest.steps, "window_from": rest.source,
        "tolerances": {n: tol for n, tol in zip(NAMES[:order + 1], settle.TOLERANCES,
                                                strict=False)},
        "tolerance_units": "L, L/s, L/s^2, L/s^3 per axis; L: the largest max - min over the "
                           "axes of the path's waypoints",
        "cut": "each path's exports stop at the first sample from which it stays within the "
               "tolerances of its last waypoint to the end of the window, and never before "
               "its own end (path_length); settle_time is the time from the path's arrival at "
               "its last waypoint (the first sample from which its reference stays there) to "
               "that first sample at rest"}}


def arrays(point, res: dict, plant, reference, scales, own_length, dt: float) -> dict:
    """Where solved paths come to rest (:func:`lqtjax.paths.settle.at_rest`), as the per-path
    arrays of a settled run: ``length``, ``mask`` (to rest), ``path_length`` (to the last
    waypoint), ``settle_time``, ``settled`` and ``rest_ratio`` (at the window's end: position
    error, speed, ... over their tolerances, max over the axes; ``<= 1`` at rest).

    Args:
        point: the solution at its samples (:func:`lqtjax.paths.trajectory.at_samples`).
        res: ``x`` and ``u`` of the solve. reference: ``(B, K, p)`` the extended references.
        scales: ``(B,)`` ``L``. own_length: ``(B,)`` samples to the last waypoint. dt: [s].
    """
    from lqtjax.paths import settle

    derivatives = [point.velocity, point.acceleration]
    if ORDERS.get(plant.name, 2) >= 3:
        derivatives += settle.output_derivatives(plant.system, res["x"], res["u"], 3)[2:]
    rest = settle.at_rest(point.position, derivatives, reference, np.asarray(scales),
                          own_length, dt)
    mask = np.arange(np.shape(reference)[1])[None, :] < rest.length[:, None]
    return {"mask": mask, "length": rest.length, "path_length": np.asarray(own_length),
            "settle_time": rest.settle_time, "settled": rest.settled, "rest_ratio": rest.worst}


def per_path(found: dict, b: int) -> dict:
    """Path ``b``'s ``settle_time`` [s] (None if not at rest) and ``settled``, for its JSON
    export; nothing with ``--end moving``."""
    if "settle_time" not in found:
        return {}
    settled = bool(found["settled"][b])
    return {"settle_time": float(found["settle_time"][b]) if settled else None,
            "settled": settled}


def report(found: dict, path_ids, rest: Plan) -> tuple[dict, list[str]]:
    """``({"settle_time": {id: s or None}, ...}, warnings)`` for the summary and metadata, from
    the arrays of :func:`arrays` (``found``)."""
    settled, settle_time = np.asarray(found["settled"]), np.asarray(found["settle_time"])
    times = {pid: (float(t) if ok else None)
             for pid, t, ok in zip(path_ids, settle_time, settled, strict=True)}
    warnings = []
    for b in np.flatnonzero(~settled):
        over = ", ".join(f"{NAMES[j]} {r:.3g}x" for j, r in enumerate(found["rest_ratio"][b])
                         if r > 1)
        warnings.append(
            f"path {path_ids[b]!r} is not at rest on its last waypoint by the end of the "
            f"settle window ({over} the tolerance there): its exports run to the window's end "
            f"and end moving; use a longer --settle-window (now {rest.window:g} s) or larger "
            "weights")
    return {"settle_time": times,
            "max_settle_time": float(settle_time[settled].max()) if settled.any() else None,
            "unsettled_paths": [path_ids[b] for b in np.flatnonzero(~settled)]}, warnings


def record(meta: dict, found: dict, path_ids, rest: Plan) -> None:
    """Warn of the paths not at rest; the settle times and the warnings into ``meta``."""
    results, warnings = report(found, path_ids, rest)
    warn(warnings)
    meta.update(results, settle_warnings=warnings)


def summary(meta: dict) -> dict:
    """The end's part of the printed summary."""
    keys = ("end", "settle_time", "max_settle_time", "unsettled_paths")
    window = {"settle_window": meta["settle"]["window"]} if "settle" in meta else {}
    return {**{k: meta[k] for k in keys if k in meta}, **window}


def warn(warnings: list[str]) -> None:
    for w in warnings[:MAX_WARNINGS]:
        print(f"lqtjax generate: warning: {w}", file=sys.stderr)
    if len(warnings) > MAX_WARNINGS:
        print(f"lqtjax generate: warning: {len(warnings) - MAX_WARNINGS} more paths are not at "
              "rest (unsettled_paths in the summary)", file=sys.stderr)
