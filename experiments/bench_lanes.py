"""Compacting finished lanes (``lqtjax.constrained.lanes``): ``time_scale`` and ``segment_scale``
at a batch, with ``compact=False`` (one ``vmap`` of the whole search: every probe's loop runs
until its slowest path) and ``compact=True`` (each probe in rounds, the finished paths left
out), on the same inputs in one run.

The cases of ``limits_vs_peers.py`` (2-D task space and 6 joints, triple integrator per axis,
its limits, ``dt = 0.02``, ``Weights(Q=1e4, P=1e-2)``, its ``SETTINGS``, polyline deviation
<= 0.05; ``time_scale`` with ``--steps`` halvings, ``segment_scale`` with ``--seg-steps`` and
``--rounds`` on the waypoints timed at path speed vmax). Per row: the run time per path (the
second call), the compile time (the first call less the second), the speed-up of the
compacted run over the plain one, and whether both gave the same factors (relative 1e-9) and
verdicts, and samples within 1e-3 of the extent (the compacted search keeps the last feasible
probe's solution, the plain one re-solves at its factors: both within the stopping tolerance).

    python experiments/bench_lanes.py [--batch 16] [--cases 6joint] [--methods time_scale]
        [--compare compact|polish_warm] [--out results/bench_lanes.json]

``--compare polish_warm`` times instead the compacted search at two values of
``Settings.polish_warm`` (``--polish-warm none,10``: the first polishing attempt of a probe
warm-started from an earlier feasible one at ``polish_start`` as a cold one's, or after 10
iterations), the same columns (``plain``: the first value, ``compact``: the second in the
JSON).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from limits_vs_peers import CASES, SETTINGS, lqtjax_problem, waypoint_times  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax import constrained as C  # noqa: E402

WEIGHTS = lqt.Weights(Q=1e4, P=1e-2)


def call(method, problem, B, variant, a):
    """One search; ``variant``: ``compact=`` (``--compare compact``) or the compacted search with
    ``Settings.polish_warm =`` it (``--compare polish_warm``)."""
    system, limits, refs, x0, wps, times, n_steps = problem
    settings, compact = SETTINGS, variant
    if a.compare == "polish_warm":
        pw = [None if v == "none" else int(v) for v in a.polish_warm.split(",")]
        settings, compact = SETTINGS._replace(polish_warm=pw[int(variant)]), True
    if method == "time_scale":
        sol = C.time_scale(system, WEIGHTS, refs[:B], a.dt, limits, x0[:B],
                           max_deviation=a.max_deviation, steps=a.steps, deviation="path",
                           settings=settings, compact=compact)
        return sol, sol.scale
    seg = C.segment_scale(system, WEIGHTS, wps[:B], times[:B], a.dt, limits, x0[:B],
                          n_steps=n_steps, max_deviation=a.max_deviation, s_max=a.s_max,
                          steps=a.seg_steps, rounds=a.rounds, settings=settings,
                          compact=compact)
    return seg.solution, seg.factors


def timed(fn, repeats):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return out, min(runs), max(first - min(runs), 0.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--cases", default="6joint")
    ap.add_argument("--methods", default="time_scale,segment_scale")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--max-deviation", type=float, default=0.05)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--s-max", type=float, default=4.0)
    ap.add_argument("--seg-steps", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--compare", default="compact", choices=("compact", "polish_warm"),
                    help="what the two columns differ in: compact=False/True, or (both "
                         "compacted) Settings.polish_warm=False/True")
    ap.add_argument("--polish-warm", default="none,10",
                    help="with --compare polish_warm: Settings.polish_warm of the two columns")
    ap.add_argument("--out", type=Path, default=Path("results/bench_lanes.json"))
    a = ap.parse_args(argv)
    rows = []
    names = (("plain", "compact") if a.compare == "compact" else
             tuple(f"pw={v}" for v in a.polish_warm.split(",")))
    head = (f"{'case':7}{'method':15}{'B':>6}{names[0] + ' ms/path':>15}"
            f"{names[1] + ' ms/path':>17}{'speed-up':>10}"
            f"{'compile ' + names[0] + '/' + names[1] + ' s':>25}{'same':>6}")
    print(head, flush=True)
    for case in a.cases.split(","):
        spec = CASES[case]
        lim = {k: spec[k] for k in "vaj"}
        wps = np.asarray(lqt.references.random_waypoints(jax.random.key(spec["seed"]), a.batch,
                                                         spec["n_wp"], spec["dof"]))
        system, limits, refs, x0 = lqtjax_problem(wps, lim, a.dt)
        times = waypoint_times(wps, lim["v"])
        n_steps = int(np.ceil(a.s_max * times[:, -1].max() / a.dt - 1e-9))
        problem = (system, limits, refs, x0, wps, times, n_steps)
        for method in a.methods.split(","):
            res = {}
            for compact in (False, True):
                fn = lambda c=compact, m=method, pb=problem: call(m, pb, a.batch, c, a)  # noqa: E731
                (sol, s), t, comp = timed(fn, a.repeats)
                res[compact] = dict(sol=sol, s=np.asarray(s), t=t, compile=comp)
            p, c = res[False], res[True]
            extent = float(np.abs(wps).max())
            dy = float(np.abs(np.asarray(c["sol"].y) - np.asarray(p["sol"].y)).max()) / extent
            same = (np.allclose(c["s"], p["s"], rtol=1e-9, atol=0)
                    and np.array_equal(np.asarray(c["sol"].feasible),
                                       np.asarray(p["sol"].feasible)) and dy <= 1e-3)
            row = dict(case=case, method=method, B=a.batch, N=int(refs.shape[1] - 1),
                       plain_s=p["t"], compact_s=c["t"], plain_compile_s=p["compile"],
                       compact_compile_s=c["compile"], speedup=p["t"] / c["t"], same=bool(same),
                       max_factor_diff=float(np.abs(c["s"] - p["s"]).max()),
                       max_y_diff_over_extent=dy,
                       feasible=int(np.sum(np.asarray(c["sol"].feasible))),
                       iterations_max=int(np.asarray(p["sol"].iterations).max()),
                       iterations_median=float(np.median(np.asarray(p["sol"].iterations))),
                       iterations_median_compact=float(np.median(np.asarray(
                           c["sol"].iterations))),
                       iterations_max_compact=int(np.asarray(c["sol"].iterations).max()),
                       compare=a.compare, factors_plain=p["s"].tolist(),
                       factors_compact=c["s"].tolist())
            rows.append(row)
            print(f"{case:7}{method:15}{a.batch:>6}{1e3 * p['t'] / a.batch:>15.1f}"
                  f"{1e3 * c['t'] / a.batch:>17.1f}{row['speedup']:>10.2f}"
                  f"{p['compile']:>12.1f} / {c['compile']:<10.1f}{'yes' if same else 'NO':>6}",
                  flush=True)
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_text(json.dumps(dict(rows=rows, args=vars(a), machine=platform.platform(),
                                             jax=jax.__version__, cpu_count=__import__(
                                                 "os").cpu_count()), indent=1, default=str))


if __name__ == "__main__":
    main()
