"""iLQT on the MJX hydraulic arm with its pressure states beside the §6 linear servo-model law
(issue 21, item 3(c)), on held-out paths at increasing speed.

Held-out paths: random joint-space waypoint polylines (``lqt.references.random_waypoint_paths``,
seed ``--seed``, nothing tuned on them), the same waypoints traversed at ``--speeds`` times the
paper's 0.5 rad/s (the §6 saw-tooth's slope) over a ``--duration`` s window (the slow ones do
not reach the last waypoint in it). The arm: ``hydraulic_plant("hydraulic_arm")`` (3 joints,
gravity, coupling between shoulder and elbow, load pressures (5)-(6) per joint at 1 ms, the
valve clipped at ``--u-max``), controller period ``--period`` (the TR400's 10 ms).

Both rows use the *same controller structure*: the §6 P feedback on the measured joint
positions, ``v_k = -Kp (q_k - qbar_k) + vbar_k`` (``Kp`` of ``TR400_JOINTS``), held for the
period; only the plan ``(qbar, vbar)`` differs:

- ``linear LQT (41)-(43)``: the paper's law, ``lqtjax.mjx.control.servo_controller(law=
  "lqt_simplified")``: the LQT plan of the simplified servo model (39) per joint (``Q = Kp^2``,
  ``P = 1``), which knows nothing of gravity,
  coupling, the inertia's variation or the hydraulic resonance; ``lqt_full`` (47), the
  sub-optimal h of the full linear joint (7)-(9), is a second row.
- ``iLQT``: ``lqt.ilqt`` on ``lqtjax.mjx.ilqt.hydraulic_step`` (the same MJX arm and pressure
  integration as the rollout), state ``[q; q'; p_L]`` (9), the same weights (``period Kp^2`` on
  the joint errors, ``period`` on the valve commands, no end weight, as (43)), valve box limits
  ``u_limits = (-u_max, u_max)``, warm-started by the valve commands the (41)-(43) law applies
  in its own MJX rollout (``hydraulic_warm_start``: iteration 0 is that row's trajectory).
  Its plan ``(xbar, vbar)`` then runs under the P feedback above (``f = vbar + Kp qbar``).

Every plan (the laws' and iLQT's) runs ``--extend`` s past the window along the path and is cut
to the window: (43)'s ``h(t_f) = 0`` would fade the laws' feedforward over the last ``1 / (K
Kp)`` s (the P loop then pulls the arm towards ``q = 0``), and iLQT's unweighted end would let
the last valve commands go. Every tracking number is from ``lqtjax.mjx.plants.rollout`` (1 ms,
valve clipped) over the window: RMS and largest joint error norm over the 1 ms rows (and when
the largest came), iLQT's cost ``J`` of the rollout (its weights, the applied commands), the
share of controller samples whose demanded valve command (before the clip) exceeds ``u_max`` on
some joint, the peak demand; iLQT's iterations, status and solve time (second call; the first
compiles) beside the linear law's controller + rollout time in the same run; and the (41)-(43)
law's static offset (the reference held at each path's start: gravity against the P loop).
Prints a table, writes JSON::

    python experiments/ilqt_hydraulic.py [--out results/ilqt_hydraulic.json] [--paths 2]
        [--speeds 0.5 1 2] [--duration 2] [--u-max 1]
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
from lqtjax.mjx import control as mc  # noqa: E402
from lqtjax.mjx import ilqt as mi  # noqa: E402
from lqtjax.mjx import plants as mp  # noqa: E402

PAPER_SPEED = 0.5  # [rad/s] the §6 saw-tooth's slope
CENTER, EXTENT = (0.0, 0.5, -0.5), 0.4  # waypoint box [rad] (as experiments/ilqt_mjx.py's arm)


def metrics(plant, ro, ctrl, ref_fine, u_max, n_sub):
    """Per path: e_rms, e_max [rad] over the 1 ms rows; demanded valve (pre-clip) at samples."""
    q, r = np.asarray(ro.q), np.asarray(ref_fine)
    err = np.linalg.norm(q - r, axis=-1)
    qs = q[:, ::n_sub]
    demand = np.einsum("bkij,bkj->bki", np.asarray(ctrl.gains)[:, :-1], qs[:, :-1]) + \
        np.asarray(ctrl.feedforward)[:, :-1]
    return dict(e_rms=np.sqrt(np.mean(err**2, -1)), e_max=err.max(-1),
                t_e_max=plant.dt * err.argmax(-1),
                saturated=np.mean(np.any(np.abs(demand) > u_max * (1 + 1e-9), -1), -1),
                peak_valve=np.abs(demand).max(axis=(1, 2)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/ilqt_hydraulic.json")
    ap.add_argument("--paths", type=int, default=2, help="paths per speed")
    ap.add_argument("--speeds", type=float, nargs="+", default=(0.5, 1.0, 2.0),
                    help="path speeds, times the paper's 0.5 rad/s")
    ap.add_argument("--seed", type=int, default=2027, help="held-out paths (no tuning uses it)")
    ap.add_argument("--waypoints", type=int, default=4)
    ap.add_argument("--duration", type=float, default=2.0, help="s")
    ap.add_argument("--period", type=float, default=0.01, help="controller period, s")
    ap.add_argument("--u-max", type=float, default=1.0, help="valve limit (rad/s at K = 1)")
    ap.add_argument("--extend", type=float, default=0.5,
                    help="s: every plan runs this far past the window along the path (as "
                         "tuning's hydraulic_problem), then is cut to it")
    args = ap.parse_args(argv)
    plant = mp.hydraulic_plant("hydraulic_arm", site=None, u_max=args.u_max)
    nv, n_sub = plant.model.nv, mp.substeps(args.period, plant.dt)
    n = round(args.duration / args.period)
    S, B = len(args.speeds), args.paths
    # the same waypoints at every speed: (S B, n n_sub + 1, 3) on the 1 ms grid
    w = lqt.references.random_waypoints(jax.random.key(args.seed), B, args.waypoints, nv,
                                        extent=EXTENT, center=jnp.asarray(CENTER))
    speeds = PAPER_SPEED * jnp.repeat(jnp.asarray(args.speeds), B)
    n_ext = round(args.extend / args.period)  # planned past the window, cut to it
    ref_ext = jax.vmap(lambda w, s: lqt.references.waypoint_path(
        w, s, plant.dt, (n + n_ext) * n_sub))(jnp.tile(w, (S, 1, 1)), speeds)
    ref = ref_ext[:, :n * n_sub + 1]
    kp = jnp.asarray([s.kp for s in mp.TR400_JOINTS])
    W = lqt.Weights(Q=args.period * kp**2, P=args.period * jnp.ones(nv), S=None)

    def cut(c):
        return mp.AffineController(c.gains[..., :n + 1, :, :], c.feedforward[..., :n + 1, :],
                                   c.period)

    def cost(ro, ctrl):
        """iLQT's J over the window: period/2 sum_k<n (Kp^2 e_k^2 + v_k^2), v the applied."""
        e = ro.q[:, ::n_sub][:, :n] - ref[:, ::n_sub][:, :n]
        v = ro.u[:, ::n_sub][:, :n]
        return np.asarray(0.5 * (jnp.sum(W.Q * e**2, (1, 2)) + jnp.sum(W.P * v**2, (1, 2))))

    roll = jax.jit(jax.vmap(lambda c, q0: mp.rollout(plant, c, q0)))
    laws = {"linear LQT (41)-(43)": "lqt_simplified", "linear LQT (47), full h": "lqt_full"}
    rows, ctrls = {}, {}
    print(f"{S * B} paths, N = {n} (+ {n_ext} planned past the window): linear laws ...",
          flush=True)
    for name, law in laws.items():
        make = jax.jit(jax.vmap(lambda r, law=law: mc.servo_controller(
            plant, r, mp.TR400_JOINTS, law, period=args.period)))
        times = []
        for _ in range(2):  # the first call compiles
            t0 = time.perf_counter()
            c = make(ref_ext)
            ro = jax.block_until_ready(roll(cut(c), ref[:, 0]))
            times.append(time.perf_counter() - t0)
        ctrls[law] = c
        rows[name] = dict(metrics(plant, ro, cut(c), ref, args.u_max, n_sub), J=cost(ro, cut(c)),
                          time_s=times[1])

    # iLQT: warm start = the (41)-(43) law's applied commands; same weights; valve limits
    c0 = ctrls["lqt_simplified"]
    v0 = jax.jit(jax.vmap(lambda c, q0: mi.hydraulic_warm_start(plant, c, q0)))(c0, ref[:, 0])
    x0 = mi.hydraulic_state(plant, ref[:, 0])
    step = mi.hydraulic_step(plant, args.period, saturate=False)
    rc = ref_ext[:, ::n_sub]
    times = []
    print("iLQT (the first call compiles for minutes) ...", flush=True)
    for _ in range(2):
        t0 = time.perf_counter()
        sol = lqt.ilqt(step, W, rc, x0, v0, output=mi.joint_output(plant),
                       u_limits=mi.valve_limits(plant))
        jax.block_until_ready(sol.u)
        times.append(time.perf_counter() - t0)
    qbar = sol.x[:, :n + 1, :nv]
    vbar = sol.u[:, :n + 1]
    ci = mp.AffineController(cut(c0).gains, vbar + kp * qbar, args.period)  # the same P loop
    ro = roll(ci, ref[:, 0])
    rows["iLQT (MJX, u_limits)"] = dict(metrics(plant, ro, ci, ref, args.u_max, n_sub),
                                        J=cost(ro, ci), time_s=times[1],
                                        iterations=np.asarray(sol.iterations),
                                        status=np.asarray(sol.status))
    plan_gap = float(jnp.max(jnp.abs(ro.q[:, ::n_sub] - qbar)))
    # iteration 0 is the (41)-(43) law's trajectory: its cost equals that rollout's
    ro0 = roll(c0, ref[:, 0])
    e0 = ro0.q[:, ::n_sub] - rc
    J0 = 0.5 * (jnp.sum(W.Q * e0[:, :-1] ** 2, (1, 2)) + jnp.sum(W.P * v0**2, (1, 2)))
    cost_gap = float(jnp.max(jnp.abs(J0 - lqt.ilqt(
        step, W, rc, x0, v0, output=mi.joint_output(plant), u_limits=mi.valve_limits(plant),
        settings=lqt.ILQTSettings(max_iter=0)).cost) / J0))

    # the P loop's static offset under gravity: the (41)-(43) law holding each path's start
    hold = jnp.broadcast_to(ref_ext[:, :1], ref_ext.shape)
    ro_h = roll(cut(jax.vmap(lambda r: mc.servo_controller(
        plant, r, mp.TR400_JOINTS, "lqt_simplified", period=args.period))(hold)), ref[:, 0])
    offset = np.abs(np.asarray(ro_h.q[:, -1] - hold[:, 0])).max(0)  # per joint, at the end

    table = {}
    for i, s in enumerate(args.speeds):
        sl = slice(i * B, (i + 1) * B)
        table[f"{s:g}x"] = {name: {k: (float(np.mean(v[sl])) if k not in ("time_s",) else v)
                                   if k not in ("iterations", "status") else v[sl].tolist()
                                   for k, v in r.items()} for name, r in rows.items()}
    results = {"args": vars(args), "machine": platform.platform(), "kp": kp.tolist(),
               "speeds_rad_s": [PAPER_SPEED * s for s in args.speeds], "table": table,
               "ilqt_first_call_s": times[0], "ilqt_plan_vs_rollout_max_abs_rad": plan_gap,
               "warm_start_cost_vs_law_rollout_max_rel": cost_gap,
               "law_static_offset_rad": offset.tolist()}
    print(f"\nhydraulic arm, {B} held-out paths per speed, N = {n} at {args.period * 1e3:g} ms, "
          f"valve limit {args.u_max:g}; times per batch of {S * B} (iLQT first call "
          f"{times[0]:.0f} s)")
    print(f"{'speed':<7}{'method':<26}{'e_rms mrad':>11}{'e_max mrad':>11}{'at s':>6}"
          f"{'J':>9}{'sat %':>7}{'peak |v|':>9}{'time s':>8}  iterations (status)")
    for sp, rws in table.items():
        for name, r in rws.items():
            it = f"{r['iterations']} ({r['status']})" if "iterations" in r else ""
            print(f"{sp:<7}{name:<26}{1e3 * r['e_rms']:>11.2f}{1e3 * r['e_max']:>11.2f}"
                  f"{r['t_e_max']:>6.2f}{r['J']:>9.4f}{100 * r['saturated']:>7.1f}"
                  f"{r['peak_valve']:>9.3f}{r['time_s']:>8.2f}  {it}")
    print(f"iLQT plan vs its P-feedback rollout: max |dq| = {plan_gap:.2e} rad; warm start's "
          f"cost vs the (41)-(43) rollout's: max rel. diff. {cost_gap:.1e}")
    print("the (41)-(43) law holding each path's start: offset after the window, largest over "
          f"the paths, per joint: {np.round(1e3 * offset, 2).tolist()} mrad")
    if args.out:
        save_json(args.out, results)
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
