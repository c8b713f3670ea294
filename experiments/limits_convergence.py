"""ADMM convergence of :func:`lqtjax.constrained.solve_constrained` on random waypoint families.

Families (issue 19): 2, 3 and 6 axes; the double and the triple integrator; path speeds 0.5-4x
the velocity limit; N = 100 and 1000 steps (``--long`` adds N = 2000). Per family: the
iteration counts (median, 99th percentile, max), the max_iter stops, the statuses, the largest
bound violation, in float64 and float32, at default settings. Prints a table and writes JSON.

    python experiments/limits_convergence.py --out results/limits_convergence.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import lqtjax as lqt  # noqa: E402
from lqtjax import constrained as C  # noqa: E402
from lqtjax.paths.references import random_waypoint_paths  # noqa: E402

VMAX, AMAX, JMAX, DT = 0.8, 3.0, 20.0, 0.01


def family(plant: str, axes: int, speed: float, N: int, B: int, dtype, seed: int = 0):
    system = (lqt.systems.triple_integrator(axes, dtype=dtype) if plant == "triple"
              else lqt.systems.double_integrator(axes, dtype=dtype))
    limits = (C.derivative_limits(system, vmax=VMAX, amax=AMAX, jmax=JMAX) if plant == "triple"
              else C.derivative_limits(system, vmax=VMAX, amax=AMAX))
    key = jax.random.PRNGKey(seed + 1000 * axes + N)
    r = random_waypoint_paths(key, B, 5, axes, DT, N, speed=speed * VMAX, extent=1.0,
                              dtype=dtype)
    return system, limits, r


def run(plant, axes, speed, N, B, dtype, settings=C.DEFAULT_SETTINGS):
    system, limits, r = family(plant, axes, speed, N, B, dtype)
    W = lqt.Weights(Q=1e4, P=1.0)
    t = time.perf_counter()
    sol = C.solve_constrained(system, W, r, DT, limits, settings=settings)
    jax.block_until_ready(sol.x)
    wall = time.perf_counter() - t
    it = np.asarray(sol.iterations)
    st = np.asarray(sol.status)
    return {
        "plant": plant, "axes": axes, "speed_x_vmax": speed, "N": N, "B": B,
        "dtype": jnp.dtype(dtype).name, "median_it": float(np.median(it)),
        "p99_it": float(np.percentile(it, 99)), "max_it": int(it.max()),
        "max_iter_stops": int(np.sum(st == C.MAX_ITER)),
        "statuses": {C.STATUS_NAMES[int(s)]: int(np.sum(st == s)) for s in np.unique(st)},
        "feasible": int(np.sum(np.asarray(sol.feasible))),
        "polished": float(np.mean(np.asarray(sol.polished))),
        "max_violation": float(np.max(np.asarray(sol.violation))),
        "wall_s_incl_compile": wall,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/limits_convergence.json"))
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--long", action="store_true", help="add N = 2000")
    ap.add_argument("--quick", action="store_true", help="one N, float64 only")
    ap.add_argument("--axes", default="2,3,6", help="comma separated (2,3,6)")
    ap.add_argument("--N", default=None, help="comma separated steps (default 100,1000)")
    ap.add_argument("--plants", default="double,triple", help="comma separated")
    ap.add_argument("--speeds", default="0.5,1,2,4", help="comma separated, x vmax")
    ap.add_argument("--dtypes", default=None, help="comma separated (float64,float32)")
    ap.add_argument("--settings", default="{}",
                    help='JSON of Settings fields to change, e.g. \'{"polish": false}\'')
    a = ap.parse_args(argv)
    Ns = (100,) if a.quick else ((100, 1000, 2000) if a.long else (100, 1000))
    Ns = tuple(int(v) for v in a.N.split(",")) if a.N else Ns
    axes_list = tuple(int(v) for v in a.axes.split(","))
    dtypes = (jnp.float64,) if a.quick else (jnp.float64, jnp.float32)
    dtypes = tuple(jnp.dtype(d) for d in a.dtypes.split(",")) if a.dtypes else dtypes
    settings = C.DEFAULT_SETTINGS._replace(**json.loads(a.settings))
    plants, speeds = a.plants.split(","), tuple(float(v) for v in a.speeds.split(","))
    rows = []
    a.out.parent.mkdir(parents=True, exist_ok=True)
    print(f"{'plant':7}{'axes':>5}{'speed':>6}{'N':>6}{'dtype':>8}{'med':>6}{'p99':>6}{'max':>6}"
          f"{'stops':>6}{'feas':>6}{'pol':>6}{'viol':>10}")
    for plant, axes, speed, N, dtype in itertools.product(plants, axes_list, speeds, Ns,
                                                           dtypes):
        row = run(plant, axes, speed, N, a.batch, dtype, settings)
        rows.append(row)
        print(f"{plant:7}{axes:>5}{speed:>6}{N:>6}{row['dtype']:>8}{row['median_it']:>6.0f}"
              f"{row['p99_it']:>6.0f}{row['max_it']:>6}{row['max_iter_stops']:>6}"
              f"{row['feasible']:>6}{row['polished']:>6.2f}{row['max_violation']:>10.1e}",
              flush=True)
        a.out.write_text(json.dumps({"settings": settings._asdict(), "rows": rows},
                                    indent=1))
    it = np.array([r["max_it"] for r in rows])
    print(f"families {len(rows)}; max_iter stops {sum(r['max_iter_stops'] for r in rows)}; "
          f"median of medians {np.median([r['median_it'] for r in rows]):.0f}; "
          f"largest median {max(r['median_it'] for r in rows):.0f}; "
          f"largest p99 {max(r['p99_it'] for r in rows):.0f}; largest max {it.max()}; "
          f"polished {np.mean([r['polished'] for r in rows]):.2f}; "
          f"largest violation {max(r['max_violation'] for r in rows):.1e}")


if __name__ == "__main__":
    main()
