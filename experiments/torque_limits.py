"""Hard torque limits on the two-link MJX arm: the violation measured on held-out paths.

Held-out paths: random joint-space waypoint polylines (``lqt.references.random_waypoint_paths``,
seed ``--seed``, not used for any tuning; this experiment tunes nothing), tracked by the
discrete LQT at a ``--period`` controller under joint-space computed torque, limits
``--tau-max``. For each path, ``max_{k,i} |tau_i| / tau_max_i`` of:

- ``unconstrained``: the LQT plan (``lqt.solve(method="discrete")``);
- ``constrained``: the plan of :func:`lqtjax.torque_limits.plan` (inverse-dynamics boxes);

each evaluated three ways:

- ``plan@samples``: the plan's torque ``M(q_k) u_k + b(q_k, q'_k)`` at its samples (what the
  constrained plan guarantees);
- ``plan held``: the plan's torque on the 1 ms plant grid with ``u_k`` held (exact ZOH motion;
  :func:`lqtjax.torque_limits.held_torque`);
- ``rollout``: the torque the MJX arm applies while tracking the plan with the LQT feedback
  (:func:`lqtjax.torque_limits.controller`), with the matched model and with a ``--payload``
  (kg) at the end effector that the controller does not know.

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
from lqtjax import mjx_plants as mp  # noqa: E402
from lqtjax import torque_limits as TL  # noqa: E402
from lqtjax.io import save_json  # noqa: E402


def held_out_paths(args):
    """``(B, N+1, 2)`` joint references [rad], elbow kept in ``center ± extent``."""
    n = round(args.duration / args.period)
    return lqt.references.random_waypoint_paths(
        jax.random.key(args.seed), args.paths, args.waypoints, 2, args.period, n,
        speed=args.speed, extent=args.extent, center=jnp.array([0.3, 1.2]))


def rollout_ratio(plant, ctrl, x, tau_max, ref, n_sub):
    """``(ratio (B,), rms error (B,))`` of the MJX rollouts of a batch of controllers."""
    roll = jax.jit(jax.vmap(mp.rollout, in_axes=(None, mp.AffineController(None, 0, ctrl.period),
                                                 0, 0)))
    out = roll(plant, ctrl, x[:, 0, :2], x[:, 0, 2:])
    ratio = np.max(np.abs(np.asarray(out.tau[:, :-1])) / tau_max, axis=(1, 2))
    err = np.asarray(out.q[:, ::n_sub]) - np.asarray(ref)
    return ratio, np.sqrt(np.mean(np.sum(err**2, -1), -1))


def evaluate(name, plant, payload_plant, x, u, gains, ref, args, tau_max):
    n_sub = mp.substeps(args.period, plant.dt)
    ctrl = mp.AffineController.from_trajectory(gains, x, u, args.period)  # = TL.controller
    held = np.asarray(jax.jit(lambda x, u: TL.held_torque(plant, x, u, args.period))(x, u))
    tau_s = np.asarray(jax.jit(lambda x, u: TL.sample_torque(plant, x, u))(x, u))
    row = {"plan@samples": np.max(np.abs(tau_s[:, :-1]) / tau_max, axis=(1, 2)),
           "plan held": np.max(np.abs(held) / tau_max, axis=(1, 2))}
    row["rollout"], row["rms_error"] = rollout_ratio(plant, ctrl, x, tau_max, ref, n_sub)
    row[f"rollout +{args.payload:g} kg"], row["rms_error_payload"] = rollout_ratio(
        payload_plant, ctrl, x, tau_max, ref, n_sub)
    plan_err = np.asarray(x[..., :2]) - np.asarray(ref)
    row["plan_rms_error"] = np.sqrt(np.mean(np.sum(plan_err**2, -1), -1))
    return name, {k: np.asarray(v, float) for k, v in row.items()}


def summary(v):
    return {"max": float(v.max()), "median": float(np.median(v)),
            "over_1": int(np.sum(v > 1.0)), "per_path": [float(a) for a in v]}


def run_variants(plant, W, ref, args, tau_max):
    out = {}
    for mbar_name, mbar in (("mass", None), ("identity", jnp.eye(2))):
        for box in ("demand", "uniform"):
            t0 = time.perf_counter()
            tp = TL.plan(plant, W, ref, args.period, tau_max, Mbar=mbar, box=box)
            jax.block_until_ready(tp.x)
            err = np.sqrt(np.mean(np.sum((np.asarray(tp.x[..., :2] - ref))**2, -1), -1))
            out[f"Mbar={mbar_name}, box={box}"] = dict(
                seconds=time.perf_counter() - t0, within=int(np.sum(tp.feasible)),
                ratio_max=float(np.max(tp.ratio)), admm_median=float(np.median(tp.admm_iterations)),
                admm_max=int(np.max(tp.admm_iterations)), outer_max=int(np.max(tp.outer)),
                plan_rms_error_mean=float(err.mean()))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/torque_limits.json")
    ap.add_argument("--paths", type=int, default=16)
    ap.add_argument("--seed", type=int, default=2026, help="held-out paths (no tuning uses it)")
    ap.add_argument("--waypoints", type=int, default=4)
    ap.add_argument("--speed", type=float, default=1.5, help="rad/s along the polyline")
    ap.add_argument("--extent", type=float, default=0.8, help="rad about (0.3, 1.2)")
    ap.add_argument("--duration", type=float, default=2.5, help="s")
    ap.add_argument("--period", type=float, default=0.01, help="controller period, s")
    ap.add_argument("--q", type=float, default=1e5, help="Q per joint (P = 1)")
    ap.add_argument("--tau-max", type=float, nargs=2, default=(25.0, 6.0))
    ap.add_argument("--margin", type=float, default=0.03)
    ap.add_argument("--payload", type=float, default=0.3, help="kg unknown to the controller")
    ap.add_argument("--variants", action="store_true", help="also compare Mbar and box choices")
    args = ap.parse_args(argv)

    plant = mp.computed_torque_plant("two_link", space="joint")
    payload_plant = mp.computed_torque_plant("two_link", space="joint", payload=args.payload)
    tau_max = np.asarray(args.tau_max)
    W = lqt.Weights(Q=args.q, P=1.0)
    ref = held_out_paths(args)
    t0 = time.perf_counter()
    tp = TL.plan(plant, W, ref, args.period, tau_max, margin=args.margin)
    jax.block_until_ready(tp.x)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(TL.plan(plant, W, ref, args.period, tau_max, margin=args.margin).x)
    t_again = time.perf_counter() - t0
    x0 = jnp.concatenate([ref[:, 0], jnp.zeros_like(ref[:, 0])], -1)
    sol0 = lqt.solve(lqt.mjx_control.tracking_system(plant), W, ref, args.period, x0,
                     method="discrete")
    rows = dict([evaluate("unconstrained", plant, payload_plant, sol0.x, sol0.u, sol0.G, ref,
                          args, tau_max),
                 evaluate("constrained", plant, payload_plant, tp.x, tp.u, tp.gains, ref, args,
                          tau_max)])
    cols = ["plan@samples", "plan held", "rollout", f"rollout +{args.payload:g} kg"]
    print(f"max |tau_i|/tau_max_i over {args.paths} held-out paths (median in brackets; paths "
          f"over 1), tau_max = {tuple(args.tau_max)} N m, period {args.period} s, Q = {args.q:g}")
    print(f"{'':15s}" + "".join(f"{c:>24s}" for c in cols) + f"{'rms err [rad]':>16s}")
    for name, r in rows.items():
        cells = "".join(f"{r[c].max():8.3f} ({np.median(r[c]):5.3f}) {int(np.sum(r[c] > 1)):3d}"
                        f"{'':3s}" for c in cols)
        print(f"{name:15s}{cells}{r['rms_error'].mean():12.4f}")
    print(f"plan: {int(np.sum(tp.feasible))}/{args.paths} within the limit; outer iterations "
          f"max {int(tp.outer.max())}; ADMM iterations median {np.median(tp.admm_iterations):.0f}"
          f", max {int(tp.admm_iterations.max())}; {t_first:.1f} s with compilation, "
          f"{t_again:.1f} s again")
    report = {
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()},
        "ratio": {n: {c: summary(r[c]) for c in cols} for n, r in rows.items()},
        "rms_error": {n: {"rollout": summary(r["rms_error"]),
                          "rollout_payload": summary(r["rms_error_payload"]),
                          "plan": summary(r["plan_rms_error"])} for n, r in rows.items()},
        "plan": {"within": int(np.sum(tp.feasible)), "status": [int(s) for s in tp.status],
                 "outer": [int(o) for o in tp.outer],
                 "admm_iterations": [int(a) for a in tp.admm_iterations],
                 "seconds_first": t_first, "seconds_again": t_again},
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
