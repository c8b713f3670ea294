"""Hard v/a/j limits: lqtjax's constrained LQT beside Ruckig and TOPP-RA on the same paths.

The paths are random waypoint polylines (2-D task space and 6 joints), the limits the same
per-axis |v|, |a|, |j| for every method:

- Ruckig (community edition: no intermediate waypoints): rest-to-rest from waypoint to
  waypoint with phase synchronisation (straight segments, time-optimal per segment, jerk-limited).
- TOPP-RA: time-optimal parameterisation of a cubic spline through the waypoints (chord-length
  knots) under |v| and |a| limits (it has no jerk limit: jerk is reported, not bounded).
- lqtjax: the constrained discrete LQT (:mod:`lqtjax.constrained`) of a triple integrator per
  axis (u = jerk) tracking the polyline at path speed ``vmax``, with
  :func:`lqtjax.constrained.time_scale` choosing per path the smallest slow-down under which the
  limits hold, the path ends at rest on the last waypoint, and the distance to the polyline
  (``--deviation path``, default; ``time``: the time-aligned tracking error) stays below
  ``--max-deviation``; and with :func:`lqtjax.constrained.segment_scale` (a factor per
  waypoint segment: the waypoints timed at path speed ``vmax``, retimed, on the fixed ``dt``
  grid, at rest on the last waypoint); each at B = 1 (one path per call, compiled once) and at
  B = ``--batch`` (one call for the whole batch: the per-path time is the call's run time over
  B, the compile time the first call's less the second's).

Durations are also given as the ratio to Ruckig's (rest-to-rest segments, time-optimal per
segment: an upper bound of the waypoint-passing optimum), the mean over paths of the per-path
ratio (``x ruckig``; the batched rows against Ruckig on all their paths).

Measured per path, from the sampled trajectories: duration (time to stay within 1e-3 of the
last waypoint), largest relative violation of the v/a limits and of the jerk limit (jerk by
finite differences of the acceleration for the peers, u for lqtjax), deviation from the
polyline (max and RMS of the distance of the samples to it), peak |jerk|, compute time.

    python experiments/limits_vs_peers.py --out results [--paths 8] [--batch 1024]
        [--methods time_scale,segment_scale]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import itertools
import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import lqtjax as lqt  # noqa: E402
from lqtjax import constrained as C  # noqa: E402
from lqtjax.files.atomic import AtomicFiles  # noqa: E402
from lqtjax.plants.systems import LinearSystem  # noqa: E402

CASES = {"2d": dict(dof=2, v=1.0, a=3.0, j=30.0, n_wp=5, seed=1),
         "6joint": dict(dof=6, v=2.0, a=6.0, j=60.0, n_wp=4, seed=2)}
SETTINGS = C.Settings(eps_abs=3e-4, eps_rel=3e-4, max_iter=2000)


def triple_integrator(dof: int) -> LinearSystem:
    """Position, velocity, acceleration per axis; u = jerk (this experiment's plant)."""
    I, Z = jnp.eye(dof), jnp.zeros((dof, dof))
    return LinearSystem(jnp.block([[Z, I, Z], [Z, Z, I], [Z, Z, Z]]),
                        jnp.concatenate([Z, Z, I]), jnp.concatenate([I, Z, Z], axis=1))


def polyline_distance(y, wp):
    """Distance of each point ``y (T, p)`` to the polyline through ``wp (W, p)``: ``(T,)``."""
    a, b = wp[:-1], wp[1:]
    ab = b - a
    t = np.einsum("tsp,sp->ts", y[:, None] - a[None], ab) / np.maximum((ab**2).sum(1), 1e-30)
    proj = a[None] + np.clip(t, 0, 1)[..., None] * ab[None]
    return np.linalg.norm(y[:, None] - proj, axis=-1).min(axis=1)


def metrics(t, y, v, a, j, wp, lim):
    d = polyline_distance(y, wp)
    far = np.flatnonzero(np.abs(y - wp[-1]).max(axis=1) > 1e-3)
    duration = t[min(far[-1] + 1, len(t) - 1)] if far.size else 0.0
    va = max(np.abs(v).max() / lim["v"], np.abs(a).max() / lim["a"]) - 1
    return dict(duration=float(duration), violation_va=max(float(va), 0.0),
                violation_j=max(float(np.abs(j).max() / lim["j"] - 1), 0.0),
                dev_max=float(d.max()), dev_rms=float(np.sqrt(np.mean(d**2))),
                peak_jerk=float(np.abs(j).max()))


def run_ruckig(wp, lim, dt):
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    dof = wp.shape[1]
    otg, inp = Ruckig(dof), InputParameter(dof)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = ([lim[k]] * dof for k in "vaj")
    inp.synchronization = Synchronization.Phase
    segs, compute = [], 0.0
    for w0, w1 in itertools.pairwise(wp):
        inp.current_position, inp.target_position = w0.tolist(), w1.tolist()
        for name in ("current_velocity", "current_acceleration", "target_velocity",
                     "target_acceleration"):
            setattr(inp, name, [0.0] * dof)
        traj = Trajectory(dof)
        t0 = time.perf_counter()
        res = otg.calculate(inp, traj)
        compute += time.perf_counter() - t0
        if res not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig failed: {res}")
        segs.append(traj)
    samples, t_off = [], 0.0
    for traj in segs:
        for tk in np.arange(0.0, traj.duration, dt):
            samples.append((t_off + tk, *traj.at_time(tk)))
        t_off += traj.duration
    samples.append((t_off, *segs[-1].at_time(segs[-1].duration)))
    t = np.array([s[0] for s in samples])
    y, v, a = (np.array([s[i] for s in samples]) for i in (1, 2, 3))
    return t, y, v, a, np.diff(a, axis=0) / np.diff(t)[:, None], compute


def run_toppra(wp, lim, dt):
    import toppra
    import toppra.algorithm
    import toppra.constraint

    dof = wp.shape[1]
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    t0 = time.perf_counter()
    path = toppra.SplineInterpolator(ss / ss[-1], wp)
    cons = [toppra.constraint.JointVelocityConstraint(np.tile([-lim["v"], lim["v"]], (dof, 1))),
            toppra.constraint.JointAccelerationConstraint(
                np.tile([-lim["a"], lim["a"]], (dof, 1)))]
    jt = toppra.algorithm.TOPPRA(cons, path, parametrizer="ParametrizeConstAccel"
                                 ).compute_trajectory()
    compute = time.perf_counter() - t0
    t = np.append(np.arange(0.0, jt.duration, dt), jt.duration)
    a = jt(t, 2)
    return t, jt(t), jt(t, 1), a, np.diff(a, axis=0) / np.diff(t)[:, None], compute


def ruckig_duration(wp, lim):
    """The sum of Ruckig's rest-to-rest segment durations through ``wp (W, p)`` (no sampling)."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    dof = wp.shape[1]
    otg, inp = Ruckig(dof), InputParameter(dof)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = ([lim[k]] * dof for k in "vaj")
    inp.synchronization = Synchronization.Phase
    total = 0.0
    for w0, w1 in itertools.pairwise(wp):
        inp.current_position, inp.target_position = w0.tolist(), w1.tolist()
        traj = Trajectory(dof)
        if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
            raise RuntimeError("ruckig failed")
        total += traj.duration
    return total


def lqtjax_problem(wps, lim, dt):
    dof = wps.shape[-1]
    lengths = np.linalg.norm(np.diff(wps, axis=1), axis=-1).sum(-1)
    N = int(np.ceil((lengths.max() / lim["v"] + 0.5) / dt))
    refs = jax.vmap(lambda w: lqt.references.waypoint_path(w, lim["v"], dt, N))(jnp.asarray(wps))
    system = triple_integrator(dof)
    limits = C.derivative_limits(system, vmax=lim["v"], amax=lim["a"], jmax=lim["j"])
    return system, limits, refs, lqt.rest_state(system, refs[:, 0])


def waypoint_times(wps, speed):
    """``(B, W)`` times of the waypoints ``(B, W, p)`` along their polylines at ``speed``."""
    seg = np.linalg.norm(np.diff(wps, axis=1), axis=-1)
    return np.concatenate([np.zeros((len(seg), 1)), np.cumsum(seg, axis=-1)], -1) / speed


def run_lqtjax(method, problem, sl, args):
    """One call of ``method`` on the paths ``sl`` of ``problem``; returns (solution, seconds)."""
    system, limits, refs, x0, wps, times, n_steps = problem
    W = lqt.Weights(Q=1e4, P=1e-2)
    t0 = time.perf_counter()
    if method == "time_scale":
        sol = C.time_scale(system, W, refs[sl], args.dt, limits, x0[sl],
                           max_deviation=args.max_deviation, steps=args.steps,
                           deviation=args.deviation, settings=SETTINGS)
    else:
        sol = C.segment_scale(system, W, wps[sl], times[sl], args.dt, limits, x0[sl],
                              n_steps=n_steps, max_deviation=args.max_deviation,
                              s_max=args.s_max, steps=args.seg_steps, rounds=args.rounds,
                              settings=SETTINGS).solution
    jax.block_until_ready(sol.x)
    return sol, time.perf_counter() - t0


def lqtjax_metrics(sol, i, wp, lim, dt, dof):
    x, u = np.asarray(sol.x[i]), np.asarray(sol.u[i])
    t = np.arange(x.shape[0]) * dt * float(sol.scale[i])
    m = metrics(t, x[:, :dof], x[:, dof:2 * dof], x[:, 2 * dof:], u[:-1], wp, lim)
    m.update(scale=float(sol.scale[i]), feasible=bool(sol.feasible[i]),
             iterations=int(sol.iterations[i]))
    return m, (t, x[:, :dof], x[:, dof:2 * dof], u)


def summarise(rows, compute_per_path, ruckig=None):
    keys = ("duration", "violation_va", "violation_j", "dev_max", "dev_rms", "peak_jerk")
    agg = {k: (float(np.max([r[k] for r in rows])) if k.startswith(("violation", "dev_max",
                                                                      "peak"))
               else float(np.mean([r[k] for r in rows]))) for k in keys}
    agg["compute_ms_per_path"] = 1e3 * compute_per_path
    if ruckig is not None:  # mean and largest per-path ratio to Ruckig's duration
        ratio = np.array([r["duration"] for r in rows]) / np.asarray(ruckig[:len(rows)])
        agg["x_ruckig"], agg["x_ruckig_max"] = float(ratio.mean()), float(ratio.max())
    if "feasible" in rows[0]:
        agg["feasible_fraction"] = float(np.mean([r["feasible"] for r in rows]))
        agg["mean_scale"] = float(np.mean([r["scale"] for r in rows]))
    agg["paths"] = len(rows)
    return agg


def run_case(name, spec, args):
    dof, lim = spec["dof"], {k: spec[k] for k in "vaj"}
    B = max(args.batch, args.paths)
    wps = np.asarray(lqt.references.random_waypoints(jax.random.key(spec["seed"]), B,
                                                     spec["n_wp"], dof))
    common = wps[:args.paths]
    ruckig = np.array([ruckig_duration(wp, lim) for wp in wps])
    out, curves = {}, {}
    for peer, fn in (("ruckig", run_ruckig), ("toppra", run_toppra)):
        rows, comp = [], []
        for i, wp in enumerate(common):
            t, y, v, a, j, c = fn(wp, lim, args.dt)
            rows.append(metrics(t, y, v, a, j, wp, lim))
            comp.append(c)
            if i == 0:
                curves[peer] = (t, y, v, np.concatenate([j, j[-1:]]))
        out[peer] = summarise(rows, float(np.mean(comp)), ruckig)
    system, limits, refs, x0 = lqtjax_problem(wps, lim, args.dt)
    times = waypoint_times(wps, lim["v"])
    n_steps = int(np.ceil(args.s_max * times[:, -1].max() / args.dt - 1e-9))
    problem = (system, limits, refs, x0, wps, times, n_steps)
    for method in args.methods.split(","):
        run = lambda sl, method=method: run_lqtjax(method, problem, sl, args)  # noqa: E731
        _, compile_s = run(slice(0, 1))  # compile the B = 1 shapes
        rows, took = [], []
        for i in range(args.paths):
            sol, s = run(slice(i, i + 1))
            m, c = lqtjax_metrics(sol, 0, common[i], lim, args.dt, dof)
            rows.append(m)
            took.append(s)
            if i == 0:
                curves[method] = c
        key = f"{method}_B1"
        out[key] = summarise(rows, float(np.mean(took)), ruckig)
        out[key]["first_call_s"] = compile_s
        print(f"  {name} {key}: {1e3 * np.mean(took):.0f} ms/path", flush=True)
        if args.batch > 1:
            sl = slice(0, args.batch)
            _, first = run(sl)  # compile + run
            sol, s = run(sl)
            rows = [lqtjax_metrics(sol, i, wps[i], lim, args.dt, dof)[0]
                    for i in range(args.batch)]
            key = f"{method}_B{args.batch}"
            out[key] = summarise(rows, s / args.batch, ruckig)
            out[key].update(run_s=s, compile_s=max(first - s, 0.0))
            print(f"  {name} {key}: {1e3 * s / args.batch:.1f} ms/path, run {s:.1f} s, "
                  f"compile {first - s:.1f} s", flush=True)
    return out, curves, common[0]


def table(results):
    head = (f"{'case':7} {'method':20} {'dur [s]':>8} {'x ruck':>7} {'viol v/a':>9} "
            f"{'viol j':>9} {'dev max':>8} {'dev rms':>8} {'peak j':>8} {'ms/path':>9} "
            f"{'feas':>5}")
    lines = [head, "-" * len(head)]
    for case, methods in results.items():
        for m, r in methods.items():
            feas = f"{r['feasible_fraction']:.2f}" if "feasible_fraction" in r else "-"
            lines.append(f"{case:7} {m:20} {r['duration']:8.3f} {r.get('x_ruckig', 1.0):7.3f} "
                         f"{r['violation_va']:9.2e} {r['violation_j']:9.2e} "
                         f"{r['dev_max']:8.4f} {r['dev_rms']:8.4f} {r['peak_jerk']:8.1f} "
                         f"{r['compute_ms_per_path']:9.2f} {feas:>5}")
    return "\n".join(lines)


def figure(path, all_curves, wps, cases):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(15, 8), squeeze=False)
    for case, curves in all_curves.items():
        row = list(CASES).index(case)
        wp, lim = wps[case], cases[case]
        for name, (t, y, v, j) in curves.items():
            if row == 0:
                ax[row, 0].plot(y[:, 0], y[:, 1], label=name)
            else:
                ax[row, 0].plot(t, y[:, 0], label=name)
            ax[row, 1].plot(t, v[:, 0], label=name)
            ax[row, 2].plot(t, j[:, 0], label=name, lw=0.8)
        if row == 0:
            ax[row, 0].plot(wp[:, 0], wp[:, 1], "k:", label="waypoints")
            ax[row, 0].set(xlabel="x", ylabel="y", title="2-D path")
        else:
            ax[row, 0].set(xlabel="t [s]", ylabel="joint 1", title="6 joints: joint 1")
        for k, (key, label) in enumerate((("v", "velocity, axis 1"), ("j", "jerk, axis 1")), 1):
            for sgn in (-1, 1):
                ax[row, k].axhline(sgn * lim[key], color="k", ls="--", lw=0.6)
            ax[row, k].set(xlabel="t [s]", title=f"{case}: {label}")
        ax[row, 2].set_ylim(-3 * lim["j"], 3 * lim["j"])
        ax[row, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def versions():
    out = {"python": platform.python_version(), "jax": jax.__version__,
           "machine": platform.machine(), "cpu_count": __import__("os").cpu_count(),
           "backend": jax.default_backend()}
    for dist in ("ruckig", "toppra"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--paths", type=int, default=8, help="paths every method solves")
    ap.add_argument("--batch", type=int, default=1024,
                    help="lqtjax batch size (0 or 1: B = 1 rows only)")
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--max-deviation", type=float, default=0.05)
    ap.add_argument("--steps", type=int, default=4, help="bisection steps of time_scale")
    ap.add_argument("--deviation", default="path", choices=("path", "time"),
                    help="time_scale's deviation test: distance to the polyline or time-aligned")
    ap.add_argument("--cases", default="2d,6joint")
    ap.add_argument("--methods", default="time_scale,segment_scale",
                    help="lqtjax rows: time_scale (one factor a path), segment_scale (one a "
                         "segment)")
    ap.add_argument("--s-max", type=float, default=4.0, help="segment_scale's largest factor")
    ap.add_argument("--seg-steps", type=int, default=6, help="segment_scale's common halvings")
    ap.add_argument("--rounds", type=int, default=8, help="segment_scale's per-segment rounds")
    args = ap.parse_args(argv)
    results, curves, first = {}, {}, {}
    for case in args.cases.split(","):
        results[case], curves[case], first[case] = run_case(case, CASES[case], args)
        print(table({case: results[case]}), flush=True)
        with AtomicFiles(args.out) as files:  # after each case: a long run keeps what it has
            files.stage("limits_vs_peers.json").write_text(json.dumps(
                dict(results=results, cases=CASES, args=vars(args), versions=versions(),
                     settings=SETTINGS._asdict()), indent=2, default=float))
            figure(files.stage("limits_vs_peers.png"), curves, first, CASES)
    print(table(results))
    return results


if __name__ == "__main__":
    main()
