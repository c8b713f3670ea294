"""iLQT with torque box limits through MJX: the limits held in the rollout (issue 21, item 3(b)).

The held-out paths, the arm, the weights and the rollouts of ``experiments/ilqt_mjx.py``
(imported from it: random joint-space waypoint polylines of seed ``--seed``, the 2-link arm at
its 1 ms, a ``--period`` plan step, ``Q`` on the joint positions, ``P = 1`` on the accelerations
of CT-LQT and ``P_tau = Mbar^-T P Mbar^-1`` on the torques of iLQT), torque limits ``--tau-max``
(default (25, 6) N m on the 2-link arm). Rows:

- ``CT-LQT + ID``: the discrete LQT plan tracked by computed torque, its torque clipped at the
  limits in the rollout;
- ``iLQT``: ``lqt.ilqt`` on ``lqtjax.mjx.ilqt.torque_step`` without limits (warm start: the
  CT plan's inverse-dynamics torques), its law ``u_k + K_k (x_k - xbar_k)`` clipped;
- ``iLQT, u_limits``: the same with ``u_limits = (-tau_max, tau_max)`` (box limits in its LQ
  steps, :mod:`lqtjax.core.ilqt_limits`), the same law unclipped (the arm clips): the demand
  in the rollout is the plan's torque plus its feedback on the rollout's deviation.

Every number is from the MJX rollouts (1 ms ``mjx.step``): RMS and largest joint error at the
samples, the largest demanded ``|tau_i|`` per joint and over the limit, the share of 1 ms steps
where a demand exceeds its limit (the arm then clips), ``J_tau`` on the rollout (unscaled
weights), and the solver's iterations and status. Prints a table, writes JSON::

    python experiments/ilqt_torque_limits.py [--out results/ilqt_torque_limits.json] [--paths 4]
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
sys.path.insert(0, str(Path(__file__).resolve().parent))
import ilqt_mjx as E  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax.core.solve import feedforward  # noqa: E402
from lqtjax.files.atomic import save_json  # noqa: E402
from lqtjax.mjx import control as mc  # noqa: E402
from lqtjax.mjx import ilqt as mi  # noqa: E402
from lqtjax.mjx import plants as mp  # noqa: E402
from lqtjax.mjx import torque_limits as TL  # noqa: E402


def row(plant, roll, ref, args, W, P_tau, tau_max, sol=None):
    """``ilqt_mjx.metrics`` of a batch of rollouts, the peaks per joint, the solver's counts."""
    r = E.summary(E.metrics(plant, roll, ref, args, W, P_tau, tau_max))
    r["peak_tau"] = np.abs(np.asarray(roll[1])).max(axis=(0, 1)).tolist()  # demanded, N m
    if sol is not None:
        u = np.asarray(sol.u)
        r.update(iterations=np.asarray(sol.iterations).tolist(),
                 status=np.asarray(sol.status).tolist(),
                 plan_at_limit=float(np.mean(np.isclose(np.abs(u), tau_max, rtol=0,
                                                         atol=1e-12))))
    return r


def print_table(title, rows, tau_max):
    print(f"\n{title}")
    head = " ".join(f"peak|tau{i + 1}|" for i in range(len(tau_max)))
    print(f"{'method':<18}{'e_rms mrad':>11}{'e_max mrad':>11} {head:>26}{'max|tau|/lim':>13}"
          f"{'sat %':>7}{'J_tau':>9}  iterations (status)")
    for name, r in rows.items():
        peaks = " ".join(f"{v:11.2f}" for v in r["peak_tau"])
        it = (f"{r['iterations']} ({r['status']})" if "iterations" in r else "")
        print(f"{name:<18}{1e3 * r['e_rms']:>11.3f}{1e3 * r['e_max']:>11.3f} {peaks:>26}"
              f"{r['ratio']:>13.3f}{100 * r['saturated']:>7.1f}{r['J_tau']:>9.4g}  {it}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/ilqt_torque_limits.json")
    ap.add_argument("--arm", default="two_link", choices=sorted(E.ARMS))
    ap.add_argument("--paths", type=int, default=4)
    ap.add_argument("--seed", type=int, default=2027, help="held-out paths (no tuning uses it)")
    ap.add_argument("--waypoints", type=int, default=3)
    ap.add_argument("--duration", type=float, default=1.5, help="s")
    ap.add_argument("--period", type=float, default=0.01, help="plan step, s")
    ap.add_argument("--q", type=float, default=1e5, help="Q per joint (P = 1 on accelerations)")
    ap.add_argument("--tau-max", type=float, nargs="+", help="N m per joint (default per arm)")
    args = ap.parse_args(argv)
    arm = E.ARMS[args.arm]
    tau_max = np.asarray(arm["tau_max"] if args.tau_max is None else args.tau_max, float)
    plant = mp.computed_torque_plant(args.arm, site=None)
    nv, n_sub = plant.model.nv, mp.substeps(args.period, plant.dt)
    n = round(args.duration / args.period)
    ref = lqt.references.random_waypoint_paths(
        jax.random.key(args.seed), args.paths, args.waypoints, nv, args.period, n,
        speed=arm["speed"], extent=arm["extent"], center=jnp.asarray(arm["center"]))
    x0 = jnp.concatenate([ref[:, 0], jnp.zeros_like(ref[:, 0])], -1)
    W = lqt.Weights(Q=args.q, P=1.0)
    sol = lqt.solve(mc.tracking_system(plant), W, ref, args.period, x0, method="discrete")
    tau0 = mi.warm_start(plant, sol.x, sol.u)
    Mbar = TL.mass_and_bias(plant, jnp.asarray(arm["center"], float), jnp.zeros(nv))[0]
    Minv = np.linalg.inv(np.asarray(Mbar))
    P_tau = W.P * Minv.T @ Minv
    step, D = mi.torque_step(plant, args.period), mi.joint_output(plant)
    Wt = lqt.Weights(Q=args.period * args.q, P=args.period * P_tau, S=None)
    lim = jnp.asarray(tau_max)

    def run(limits):
        times = []
        for _ in range(2):  # the first call compiles
            t0 = time.perf_counter()
            s = lqt.ilqt(step, Wt, ref, x0, tau0, output=D, u_limits=limits)
            jax.block_until_ready(s.u)
            times.append(time.perf_counter() - t0)
        return s, times

    s_free, t_free = run(None)
    s_box, t_box = run((-lim, lim))
    G, f = sol.G, feedforward(sol)
    ct = jax.jit(jax.vmap(lambda f, x0: E.rollout(plant, E.ct_law(plant, G, f), x0, n, n_sub,
                                                  lim)))(f, x0)
    il = jax.jit(jax.vmap(lambda u, K, xb, x0: E.rollout(plant, E.ilqt_law(u, K, xb), x0, n,
                                                         n_sub, lim)))
    rows = {"CT-LQT + ID": row(plant, ct, ref, args, W, P_tau, tau_max),
            "iLQT": row(plant, il(s_free.u, s_free.K, s_free.x, x0), ref, args, W, P_tau,
                        tau_max, s_free),
            "iLQT, u_limits": row(plant, il(s_box.u, s_box.K, s_box.x, x0), ref, args, W,
                                  P_tau, tau_max, s_box)}
    plan_peak = float(np.max(np.abs(np.asarray(s_box.u)) / tau_max))
    results = {"args": vars(args), "machine": platform.platform(), "tau_max": tau_max.tolist(),
               "P_tau": P_tau.tolist(), "rows": rows, "ilqt_s": t_free, "ilqt_limits_s": t_box,
               "limited_plan_max_ratio": plan_peak}
    print_table(f"{args.arm}, {args.paths} held-out paths, N = {n}, torques clipped at "
                f"{tau_max.tolist()} N m in the rollout; iLQT {t_free[1]:.2f} s, with limits "
                f"{t_box[1]:.2f} s per batch (first calls {t_free[0]:.0f} / {t_box[0]:.0f} s)",
                rows, tau_max)
    print(f"limited plan: max |u|/tau_max = {plan_peak:.6f}, "
          f"{100 * rows['iLQT, u_limits']['plan_at_limit']:.1f} % of its inputs at a limit")
    if args.out:
        save_json(args.out, results)
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
