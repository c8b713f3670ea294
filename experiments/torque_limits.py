"""Hard torque limits on the two-link MJX arm: the violation measured on held-out paths.

Held-out paths: random joint-space waypoint polylines (``lqt.references.random_waypoint_paths``,
seed ``--seed``, not used for any tuning; this experiment tunes nothing), tracked by the
discrete LQT at a ``--period`` controller under joint-space computed torque, limits
``--tau-max``. For each path, ``max_{k,i} |tau_i| / tau_max_i`` of:

- ``unconstrained``: the LQT plan (``lqt.solve(method="discrete")``);
- ``constrained``: the plan of :func:`lqtjax.mjx.torque_limits.plan` (inverse-dynamics boxes);

each evaluated three ways:

- ``plan@samples``: the plan's torque ``M(q_k) u_k + b(q_k, q'_k)`` at its samples (what the
  constrained plan guarantees);
- ``plan held``: the plan's torque on the 1 ms plant grid with ``u_k`` held (exact ZOH motion;
  :func:`lqtjax.mjx.torque_limits.held_torque`);
- ``rollout``: the torque the MJX arm applies while tracking the plan with the LQT feedback
  (:func:`lqtjax.mjx.torque_limits.controller`), with the matched model and with ``--payloads``
  (kg) at the end effector that the controller does not know.

A second constrained row plans to ``(1 - --reserve) tau_max`` and is measured against
``tau_max``: the reserve is what the tracking feedback may add.

Also the RMS tracking error of the rollout to the reference, and the compute time. With
``--variants`` the row matrix and box shape of the bounds are compared too (``Mbar`` = mass
matrix or identity, ``box`` = demand or uniform). Prints a table, writes JSON::

    python experiments/torque_limits.py [--out results/torque_limits.json] [--paths 16]
"""

from __future__ import annotations

import argparse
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
from lqtjax.files.atomic import save_json  # noqa: E402
from lqtjax.mjx import plants as mp  # noqa: E402
from lqtjax.mjx import torque_limits as TL  # noqa: E402

#: Arms: the MJX model, joint-space centre [rad] of the waypoint box, default limits [N m].
#: The 2-link arm is planar (no gravity torque); the 3-joint arm (``hydraulic_arm``, here under
#: computed torque, site-free) carries gravity on the shoulder and elbow.
ARMS = {"two_link": dict(center=(0.3, 1.2), tau_max=(25.0, 6.0), extent=0.8, speed=1.5),
        "hydraulic_arm": dict(center=(0.0, 0.5, -0.5), tau_max=(60.0, 450.0, 150.0),
                              extent=0.5, speed=1.0)}


def held_out_paths(args, nv):
    """``(B, N+1, nv)`` joint references [rad] in ``center ± extent``."""
    n = round(args.duration / args.period)
    return lqt.references.random_waypoint_paths(
        jax.random.key(args.seed), args.paths, args.waypoints, nv, args.period, n,
        speed=args.speed, extent=args.extent, center=jnp.asarray(args.center))


def rollout_ratio(plant, ctrl, x, tau_max, ref, n_sub):
    """``(ratio (B,), rms error (B,))`` of the MJX rollouts of a batch of controllers."""
    roll = jax.jit(jax.vmap(mp.rollout, in_axes=(None, mp.AffineController(None, 0, ctrl.period),
                                                 0, 0)))
    nv = ref.shape[-1]
    out = roll(plant, ctrl, x[:, 0, :nv], x[:, 0, nv:])
    ratio = np.max(np.abs(np.asarray(out.tau[:, :-1])) / tau_max, axis=(1, 2))
    err = np.asarray(out.q[:, ::n_sub]) - np.asarray(ref)
    return ratio, np.sqrt(np.mean(np.sum(err**2, -1), -1))


def evaluate(plant, payload_plants, x, u, gains, ref, args, tau_max):
    n_sub = mp.substeps(args.period, plant.dt)
    ctrl = mp.AffineController.from_trajectory(gains, x, u, args.period)  # = TL.controller
    held = np.asarray(jax.jit(lambda x, u: TL.held_torque(plant, x, u, args.period))(x, u))
    tau_s = np.asarray(jax.jit(lambda x, u: TL.sample_torque(plant, x, u))(x, u))
    row = {"plan@samples": np.max(np.abs(tau_s[:, :-1]) / tau_max, axis=(1, 2)),
           "plan held": np.max(np.abs(held) / tau_max, axis=(1, 2))}
    row["rollout"], row["rms_error rollout"] = rollout_ratio(plant, ctrl, x, tau_max, ref, n_sub)
    for kg, pl in payload_plants.items():
        row[f"rollout +{kg:g} kg"], row[f"rms_error rollout +{kg:g} kg"] = rollout_ratio(
            pl, ctrl, x, tau_max, ref, n_sub)
    plan_err = np.asarray(x[..., :ref.shape[-1]]) - np.asarray(ref)
    row["rms_error plan"] = np.sqrt(np.mean(np.sum(plan_err**2, -1), -1))
    return {k: np.asarray(v, float) for k, v in row.items()}


def summary(v):
    return {"max": float(v.max()), "median": float(np.median(v)),
            "over_1": int(np.sum(v > 1.0)), "per_path": [float(a) for a in v]}


def run_variants(plant, W, ref, args, tau_max):
    out = {}
    for mbar_name, mbar in (("identity", None), ("mass", "mass")):
        for box in ("demand", "uniform"):
            t0 = time.perf_counter()
            tp = TL.plan(plant, W, ref, args.period, tau_max, Mbar=mbar, box=box)
            jax.block_until_ready(tp.x)
            err = np.sqrt(np.mean(np.sum((np.asarray(tp.x[..., :ref.shape[-1]] - ref))**2, -1),
                                  -1))
            out[f"Mbar={mbar_name}, box={box}"] = dict(
                seconds=time.perf_counter() - t0, within=int(np.sum(tp.feasible)),
                ratio_max=float(np.max(tp.ratio)), admm_median=float(np.median(tp.admm_iterations)),
                admm_max=int(np.max(tp.admm_iterations)), outer_max=int(np.max(tp.outer)),
                plan_rms_error_mean=float(err.mean()))
    return out


def plan_timed(plant, W, ref, args, tau_plan):
    """The plan limited to ``tau_plan``, and its time with compilation and again (compiled)."""
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        tp = TL.plan(plant, W, ref, args.period, tau_plan, margin=args.margin)
        jax.block_until_ready(tp.x)
        times.append(time.perf_counter() - t0)
    return tp, times


def print_table(rows, cols, args, tau_max):
    print(f"max |tau_i|/tau_max_i over {args.paths} held-out paths ({args.arm}, tau_max = "
          f"{tuple(float(t) for t in tau_max)} N m, period {args.period} s, Q = {args.q:g}): "
          "max (median) paths over 1")
    print(f"{'':22s}" + "".join(f"{c:>22s}" for c in cols) + f"{'rms err rollout':>17s}")
    for name, r in rows.items():
        cells = "".join(f"{r[c].max():7.3f} ({np.median(r[c]):5.3f}) {int(np.sum(r[c] > 1)):3d}"
                        f"{'':2s}" for c in cols)
        print(f"{name:22s}{cells}{r['rms_error rollout'].mean():13.4f} rad")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/torque_limits.json")
    ap.add_argument("--arm", default="two_link", choices=sorted(ARMS))
    ap.add_argument("--paths", type=int, default=16)
    ap.add_argument("--seed", type=int, default=2026, help="held-out paths (no tuning uses it)")
    ap.add_argument("--waypoints", type=int, default=4)
    ap.add_argument("--speed", type=float, help="rad/s along the polyline (default per arm)")
    ap.add_argument("--extent", type=float, help="rad about the arm's centre (default per arm)")
    ap.add_argument("--duration", type=float, default=2.5, help="s")
    ap.add_argument("--period", type=float, default=0.01, help="controller period, s")
    ap.add_argument("--q", type=float, default=1e5, help="Q per joint (P = 1)")
    ap.add_argument("--tau-max", type=float, nargs="+", help="N m per joint (default per arm)")
    ap.add_argument("--margin", type=float, default=0.03)
    ap.add_argument("--reserve", type=float, default=0.3,
                    help="a second constrained row planned to (1 - reserve) tau_max, leaving "
                         "the rest to the feedback (0: none)")
    ap.add_argument("--payloads", type=float, nargs="*", default=(0.1, 0.3),
                    help="kg at the end effector, unknown to the controller")
    ap.add_argument("--variants", action="store_true", help="also compare Mbar and box choices")
    args = ap.parse_args(argv)
    arm = ARMS[args.arm]
    args.center = arm["center"]
    args.speed = arm["speed"] if args.speed is None else args.speed
    args.extent = arm["extent"] if args.extent is None else args.extent
    tau_max = np.asarray(arm["tau_max"] if args.tau_max is None else args.tau_max)

    site = "ee" if args.payloads else None
    plant = mp.computed_torque_plant(args.arm, space="joint", site=site)
    payload_plants = {kg: mp.computed_torque_plant(args.arm, space="joint", site=site,
                                                   payload=kg) for kg in args.payloads}
    W = lqt.Weights(Q=args.q, P=1.0)
    ref = held_out_paths(args, plant.model.nv)
    nv = plant.model.nv
    x0 = jnp.concatenate([ref[:, 0], jnp.zeros_like(ref[:, 0])], -1)
    sol0 = lqt.solve(lqt.mjx_control.tracking_system(plant), W, ref, args.period, x0,
                     method="discrete")
    rows = {"unconstrained": evaluate(plant, payload_plants, sol0.x, sol0.u, sol0.G, ref, args,
                                      tau_max)}
    plans = {}
    for reserve in sorted({0.0, args.reserve}):
        name = "constrained" + (f" to {1 - reserve:g} tau" if reserve else "")
        tp, times = plan_timed(plant, W, ref, args, (1 - reserve) * tau_max)
        plans[name] = (tp, times)
        rows[name] = evaluate(plant, payload_plants, tp.x, tp.u, tp.gains, ref, args, tau_max)
    cols = ["plan@samples", "plan held", "rollout"] + [f"rollout +{kg:g} kg"
                                                        for kg in args.payloads]
    print_table(rows, cols, args, tau_max)
    for name, (tp, (t1, t2)) in plans.items():
        print(f"{name}: {int(np.sum(tp.feasible))}/{args.paths} within the limit; outer "
              f"iterations max {int(tp.outer.max())}; ADMM iterations median "
              f"{np.median(tp.admm_iterations):.0f}, max {int(tp.admm_iterations.max())}; "
              f"{t1:.1f} s with compilation, {t2:.1f} s again")
    report = {
        "config": {**{k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()},
                   "tau_max": tau_max.tolist(), "nv": nv},
        "ratio": {n: {c: summary(r[c]) for c in cols} for n, r in rows.items()},
        "rms_error": {n: {c: summary(v) for c, v in r.items() if c.startswith("rms_error")}
                      for n, r in rows.items()},
        "plans": {n: {"within": int(np.sum(tp.feasible)), "status": [int(s) for s in tp.status],
                      "outer": [int(o) for o in tp.outer],
                      "admm_iterations": [int(a) for a in tp.admm_iterations],
                      "seconds_first": t1, "seconds_again": t2}
                  for n, (tp, (t1, t2)) in plans.items()},
        "machine": {"platform": platform.platform(), "jax": jax.__version__,
                    "device": str(jax.devices()[0])},
    }
    if args.variants:
        report["variants"] = run_variants(plant, W, ref, args, tau_max)
        for k, v in report["variants"].items():
            print(f"{k:32s} within {v['within']:3d}  ratio max {v['ratio_max']:.3f}  ADMM "
                  f"median {v['admm_median']:6.0f} max {v['admm_max']:6d}  plan rms err "
                  f"{v['plan_rms_error_mean']:.4f}  {v['seconds']:.1f} s")
    print(f"wrote {save_json(args.out, report)}")


if __name__ == "__main__":
    main()
