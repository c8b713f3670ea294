"""Per-segment time scaling beside one factor per path and the sum of rest-to-rest segments.

Random 5-waypoint paths of 3 axes (the issue-19 family: ``random_waypoints(PRNGKey(seed), B,
5, 3, extent=1)`` timed at path speed 1), a triple integrator per axis, ``vmax 0.8, amax 3,
jmax 20``, ``Weights(Q=1e4, P=1)``, polyline deviation <= 0.05. Per path:

- ``segment_scale``: :func:`lqtjax.constrained.segment_scale` (a factor per segment; the
  duration to the retimed last waypoint, at rest there);
- ``time_scale``: :func:`lqtjax.constrained.time_scale` (``deviation="path"``) on the path
  alone, sampled at ``dt`` to its end: ``scale * N dt``;
- ``rest_to_rest``: the sum over segments of the time-optimal rest-to-rest duration (the
  jerk-limited 7-phase profile per axis, the slowest axis per segment: Ruckig's rest-to-rest
  segments with phase synchronisation, computed in closed form here).

    python experiments/segment_scale_vs_one.py [--paths 3] [--dt 0.05] [--s-max 3]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import lqtjax as lqt  # noqa: E402
from lqtjax import constrained as C  # noqa: E402
from lqtjax.paths import waypoints as host  # noqa: E402

VMAX, AMAX, JMAX, DEV = 0.8, 3.0, 20.0, 0.05


def _accelerate(v, a, j):
    """Time from rest to speed ``v`` under ``|acc| <= a``, ``|jerk| <= j``."""
    return v / a + a / j if v >= a * a / j else 2 * math.sqrt(v / j)


def rest_to_rest(d: float, v: float, a: float, j: float) -> float:
    """The 1-DoF time-optimal rest-to-rest duration over ``d`` (cruise at ``v`` if reached;
    otherwise the peak speed that covers ``d`` by accelerating and braking, by bisection)."""
    if d <= 0:
        return 0.0
    T = _accelerate(v, a, j)
    if v * T <= d:
        return T + d / v
    lo, hi = 0.0, v
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if mid * _accelerate(mid, a, j) > d else (mid, hi)
    return 2 * _accelerate(lo, a, j)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=3)
    ap.add_argument("--dt", type=float, default=0.05)
    ap.add_argument("--s-max", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    B, dt = args.paths, args.dt
    system = lqt.systems.triple_integrator(3)
    limits = C.derivative_limits(system, vmax=VMAX, amax=AMAX, jmax=JMAX)
    W = lqt.Weights(Q=1e4, P=1.0)
    w = np.asarray(lqt.references.random_waypoints(jax.random.PRNGKey(args.seed), B, 5, 3,
                                                   extent=1.0))
    t = np.stack([np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
                  for p in w])  # path speed 1
    start = time.perf_counter()
    seg = C.segment_scale(system, W, w, t, dt, limits, max_deviation=DEV, s_max=args.s_max,
                          steps=6, rounds=8)
    seg_s = time.perf_counter() - start
    for b in range(B):
        n0 = host.steps_for(t[b, -1], dt)
        ref = host.sample(t[b], w[b], dt, n0)[None]
        one = C.time_scale(system, W, ref, dt, limits, lqt.rest_state(system, ref[:, 0]),
                           max_deviation=DEV, deviation="path", steps=6, s_max=args.s_max)
        single = float(one.scale[0]) * n0 * dt
        r2r = sum(max(rest_to_rest(abs(d), VMAX, AMAX, JMAX) for d in step)
                  for step in np.diff(w[b], axis=0))
        per = float(seg.duration[b])
        print(f"path {b}: as timed {t[b, -1]:.3f} s, segment_scale {per:.3f} s (feasible "
              f"{bool(seg.solution.feasible[b])}, factors "
              f"{np.round(np.asarray(seg.factors[b]), 3).tolist()}), time_scale {single:.3f} s "
              f"(feasible {bool(one.feasible[0])}), rest-to-rest {r2r:.3f} s; segment_scale / "
              f"time_scale {per / single:.2f}, / rest-to-rest {per / r2r:.2f}")
    print(f"segment_scale: {seg_s:.1f} s for {B} paths, compile included")


if __name__ == "__main__":
    main()
