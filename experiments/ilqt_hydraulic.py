"""iLQT on the MJX hydraulic arm with its pressure states beside the §6 linear servo-model law
(issue 21, item 3(c)), on held-out paths at increasing speed, with a plan limit below the valve
limit and with iLQT's own LQ feedback as remedies chosen on training paths.

Paths: random joint-space waypoint polylines (``lqt.references.random_waypoints``), the same
waypoints traversed at ``--speeds`` times the paper's 0.5 rad/s (the §6 saw-tooth's slope) over
a ``--duration`` s window; ``--train-seed`` paths choose the remedies' plan limit, the
``--seed`` paths (held out, nothing chosen on them) are reported. The arm:
``hydraulic_plant("hydraulic_arm")`` (3 joints, gravity, shoulder-elbow coupling, load
pressures (5)-(6) per joint at 1 ms, the valve clipped at ``--u-max``), controller period
``--period`` (the TR400's 10 ms). Every plan is made on the payload-free arm; it is rolled out
on the arm with each of ``--payloads`` kg at the wrist (0: the perfect model; > 0: a model
error that the feedback must correct).

Every row is one law ``v_k = clip(vbar_k + K_k (x_k - xbar_k))`` on the sampled state ``x = [q;
q'; p_L]``, held for the period, in one MJX rollout (:func:`rollout`: ``hydraulic_step`` of
1 ms, the plant's own arithmetic; checked against ``lqtjax.mjx.plants.rollout`` in the run):

- ``linear LQT (41)-(43)`` / ``(47), full h``: the paper's laws (``servo_controller``), the
  plan of the linear servo models (``Q = Kp^2``, ``P = 1``), the P feedback ``K = [-Kp 0 0]``.
- ``iLQT c, P``: ``lqt.ilqt`` on ``hydraulic_step`` (the payload-free arm), the same weights
  (``period Kp^2`` on the joint errors, ``period`` on the valve commands, no end weight, as
  (43)), plan limit ``u_limits = +-c u_max``, warm-started by the (41)-(43) law's commands;
  its plan ``(xbar, vbar)`` under the same P feedback.
- ``iLQT c, K_k``: the same plan under its own LQ feedback ``K_k``
  (``lqtjax.core.ilqt_gains.feedback_gains`` along the plan: the time-varying LQR of the
  Gauss-Newton model, the locally optimal feedback for the nonlinear arm). It feeds back the
  velocities and load pressures, which the §6 controller does not measure.

``c`` per feedback: the ``--fractions`` value with the lowest mean largest error over the
training paths at the speeds >= 2x and every payload; ``c = 1`` is reported beside it.
Numbers, all from the rollouts over the window: RMS and largest joint error norm over the 1 ms
rows, iLQT's cost ``J`` of the applied commands, the share of samples whose demanded command
(before the clip) exceeds ``u_max`` on some joint, the peak demand; iLQT's iterations, status
and solve time beside the linear law's controller time. The diagnosis of each row's largest
error: its time, the plan's and the feedback's command in the sample before it, and the shares
of the 0.2 s before it with the plan at the limit (``|vbar| >= 0.98 c u_max``) and with the
demand clipped. Prints tables, writes JSON::

    python experiments/ilqt_hydraulic.py [--out results/ilqt_hydraulic.json] [--paths 2]
        [--speeds 0.5 1 2 3] [--payloads 0 10] [--fractions 0.8 0.85 0.9 0.95 1]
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
from lqtjax.core.ilqt_gains import feedback_gains  # noqa: E402
from lqtjax.files.atomic import save_json  # noqa: E402
from lqtjax.mjx import control as mc  # noqa: E402
from lqtjax.mjx import ilqt as mi  # noqa: E402
from lqtjax.mjx import plants as mp  # noqa: E402

PAPER_SPEED = 0.5  # [rad/s] the §6 saw-tooth's slope
CENTER, EXTENT = (0.0, 0.5, -0.5), 0.4  # waypoint box [rad] (as experiments/ilqt_mjx.py's arm)
LAWS = {"linear LQT (41)-(43)": "lqt_simplified", "linear LQT (47), full h": "lqt_full"}


def rollout(plant, n_sub):
    """``f(vbar (n, nv), K (n, nv, 3nv), xbar (n, 3nv), x0) -> (q (n n_sub + 1, nv), demand (n,
    nv), x (n+1, 3nv))``: the law of the module docstring, 1 ms ``hydraulic_step``s (clipped)."""
    step, nv = mi.hydraulic_step(plant), plant.model.nv

    def one(vbar, K, xbar, x0):
        def sample(x, xs):
            vb, K_k, xb = xs
            v = vb + K_k @ (x - xb)
            x1, xsub = jax.lax.scan(lambda x, _: (step(x, v),) * 2, x, None, length=n_sub)
            return x1, (xsub, v, x1)

        _, (xsub, v, xs) = jax.lax.scan(sample, x0, (vbar, K, xbar))
        q = jnp.concatenate([x0[None, :nv], xsub.reshape(-1, 3 * nv)[:, :nv]])
        return q, v, jnp.concatenate([x0[None], xs])

    return jax.jit(jax.vmap(one))


def metrics(q, demand, ref, W, n_sub, u_max, period, c_limit, vbar):
    """Per path: errors over the 1 ms rows, J, saturation, and the diagnosis of the peak."""
    q, demand, r, vbar = (np.asarray(a) for a in (q, demand, ref, vbar))
    err = np.linalg.norm(q - r, axis=-1)
    n = demand.shape[1]
    applied = np.clip(demand, -u_max, u_max)
    e = q[:, ::n_sub][:, :n] - r[:, ::n_sub][:, :n]
    J = 0.5 * (np.sum(np.asarray(W.Q) * e**2, (1, 2)) + np.sum(np.asarray(W.P) * applied**2,
                                                               (1, 2)))
    clipped = np.any(np.abs(demand) > u_max * (1 + 1e-9), -1)  # (B, n)
    at_limit = np.any(np.abs(vbar) >= 0.98 * c_limit * u_max, -1)
    i_max = err.argmax(-1)
    k = np.clip((i_max - 1) // n_sub, 0, n - 1)  # the sample whose command was held then
    b = np.arange(len(k))
    lo = np.maximum(k - round(0.2 / period), 0)
    window = lambda a: np.array([a[i, lo[i]:k[i] + 1].mean() for i in b])  # noqa: E731
    return dict(e_rms=np.sqrt(np.mean(err**2, -1)), e_max=err.max(-1), J=J,
                saturated=clipped.mean(-1), peak_valve=np.abs(demand).max(axis=(1, 2)),
                t_e_max=i_max * period / n_sub, plan_v=np.abs(vbar[b, k]).max(-1),
                feedback_v=np.abs(demand[b, k] - vbar[b, k]).max(-1),
                demand_v=np.abs(demand[b, k]).max(-1), plan_at_limit_before=window(at_limit),
                clipped_before=window(clipped))


def problem(args, plant, seed):
    """References ``(S B, n n_sub + 1, nv)`` on the 1 ms grid, and extended past the window."""
    nv, n_sub = plant.model.nv, mp.substeps(args.period, plant.dt)
    n, n_ext = round(args.duration / args.period), round(args.extend / args.period)
    w = lqt.references.random_waypoints(jax.random.key(seed), args.paths, args.waypoints, nv,
                                        extent=EXTENT, center=jnp.asarray(CENTER))
    speeds = PAPER_SPEED * jnp.repeat(jnp.asarray(args.speeds), args.paths)
    ref_ext = jax.vmap(lambda w, s: lqt.references.waypoint_path(
        w, s, plant.dt, (n + n_ext) * n_sub))(jnp.tile(w, (len(args.speeds), 1, 1)), speeds)
    return ref_ext, ref_ext[:, :n * n_sub + 1]


class Setup:
    """What every row shares: the plant, the weights, the linear laws, iLQT's warm start."""

    def __init__(self, args, plant, seed):
        self.args, self.plant = args, plant
        self.nv, self.n_sub = plant.model.nv, mp.substeps(args.period, plant.dt)
        self.n = round(args.duration / args.period)
        self.ref_ext, self.ref = problem(args, plant, seed)
        kp = jnp.asarray([s.kp for s in mp.TR400_JOINTS])
        self.kp = kp
        self.W = lqt.Weights(Q=args.period * kp**2, P=args.period * jnp.ones(self.nv), S=None)
        self.laws, self.law_s = {}, {}
        for name, law in LAWS.items():
            make = jax.jit(jax.vmap(lambda r, law=law: mc.servo_controller(
                plant, r, mp.TR400_JOINTS, law, period=args.period)))
            jax.block_until_ready(make(self.ref_ext))  # compiles
            t0 = time.perf_counter()
            self.laws[name] = jax.block_until_ready(make(self.ref_ext))
            self.law_s[name] = time.perf_counter() - t0
        c0 = self.laws["linear LQT (41)-(43)"]
        self.v0 = jax.jit(jax.vmap(lambda c, q0: mi.hydraulic_warm_start(plant, c, q0)))(
            c0, self.ref[:, 0])
        self.x0 = mi.hydraulic_state(plant, self.ref[:, 0])
        self.step = mi.hydraulic_step(plant, args.period, saturate=False)
        self.D = mi.joint_output(plant)
        self.K_P = self.state_gains(c0)  # -Kp on q: the §6 P feedback of every "P" row

    def state_gains(self, ctl):
        """A law's gains on ``q`` ``(B, n, nv, nv)`` as gains on ``x = [q; q'; p_L]``."""
        G = ctl.gains[:, :self.n]
        return jnp.concatenate([G, jnp.zeros((*G.shape[:-1], 2 * self.nv), G.dtype)], -1)

    def ilqt(self, c):
        lo, hi = mi.valve_limits(self.plant)
        t0 = time.perf_counter()
        sol = jax.block_until_ready(lqt.ilqt(
            self.step, self.W, self.ref_ext[:, ::self.n_sub], self.x0, self.v0, output=self.D,
            u_limits=(c * lo, c * hi)))
        return sol, time.perf_counter() - t0

    def plans(self, sol_by_c, feedbacks=("P", "K_k")):
        """``{name: (vbar, K, xbar, c)}`` of every row: the laws, then iLQT per c and feedback."""
        n, r = self.n, self.ref[:, ::self.n_sub][:, :self.n]
        xr = jnp.concatenate([r, jnp.zeros_like(r), jnp.zeros_like(r)], -1)
        # a law v = f + G q as vbar + K (x - xbar), xbar = [r; 0; 0]: vbar = f + G r
        out = {name: (ctl.feedforward[:, :n] + jnp.einsum("bkij,bkj->bki", ctl.gains[:, :n], r),
                      self.state_gains(ctl), xr, 1.0) for name, ctl in self.laws.items()}
        for c, (sol, K) in sol_by_c.items():
            for fb in feedbacks:
                out[f"iLQT c={c:g}, {fb}"] = (sol.u[:, :n], self.K_P if fb == "P" else K[:, :n],
                                              sol.x[:, :n], c)
        return out

    def evaluate(self, plans, rolls):
        """``{payload: {name: metrics}}`` from the rollouts of every plan on every plant."""
        out = {}
        for kg, (roll, x0) in rolls.items():
            out[kg] = {}
            for name, (vbar, K, xbar, c) in plans.items():
                q, v, _ = roll(vbar, K, xbar, x0)
                out[kg][name] = metrics(q, v, self.ref, self.W, self.n_sub, self.args.u_max,
                                        self.args.period, c, vbar)
        return out

    def solve_all(self, fractions):
        sols, times = {}, {}
        for c in fractions:
            sol, times[c] = self.ilqt(c)
            K = feedback_gains(self.step, self.W, sol.x, sol.u, output=self.D)
            sols[c] = (sol, K)
            print(f"  iLQT c = {c:g}: {times[c]:.1f} s, iterations {np.asarray(sol.iterations)}"
                  f", status {np.asarray(sol.status)}", flush=True)
        return sols, times


def rollouts(roll_fns, payload_plants, setup):
    """``{payload: (rollout, x0 of that arm at rest)}``."""
    return {kg: (roll_fns[kg], mi.hydraulic_state(pl, setup.ref[:, 0]))
            for kg, pl in payload_plants.items()}


def by_speed(args, rows, keys=None):
    """Means per speed (lists for iterations and status)."""
    B, out = args.paths, {}
    for i, s in enumerate(args.speeds):
        sl = slice(i * B, (i + 1) * B)
        out[f"{s:g}x"] = {name: {k: float(np.mean(v[sl])) for k, v in r.items()}
                          for name, r in rows.items() if keys is None or name in keys}
    return out


def choose(args, train_rows, fb):
    """The fraction with the lowest mean e_max over the training paths at >= 2x, all payloads."""
    fast = np.repeat(np.asarray(args.speeds) >= 2, args.paths)
    score = {c: np.mean([r[f"iLQT c={c:g}, {fb}"]["e_max"][fast] for r in train_rows.values()])
             for c in args.fractions}
    return min(score, key=score.get), {f"{c:g}": float(s) for c, s in score.items()}


def print_table(title, table, kg):
    print(f"\n{title}")
    print(f"{'speed':<6}{'method':<25}{'e_rms mrad':>11}{'e_max mrad':>11}{'at s':>6}{'J':>9}"
          f"{'sat %':>7}{'peak|v|':>8} | peak: {'plan|v|':>7}{'fb|v|':>7}{'at lim':>7}"
          f"{'clip':>6}")
    for sp, rows in table.items():
        for name, r in rows[kg].items():
            print(f"{sp:<6}{name:<25}{1e3 * r['e_rms']:>11.2f}{1e3 * r['e_max']:>11.2f}"
                  f"{r['t_e_max']:>6.2f}{r['J']:>9.4f}{100 * r['saturated']:>7.1f}"
                  f"{r['peak_valve']:>8.3f} | {r['plan_v']:>13.3f}{r['feedback_v']:>7.3f}"
                  f"{r['plan_at_limit_before']:>7.2f}{r['clipped_before']:>6.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/ilqt_hydraulic.json")
    ap.add_argument("--paths", type=int, default=2, help="paths per speed")
    ap.add_argument("--speeds", type=float, nargs="+", default=(0.5, 1.0, 2.0, 3.0),
                    help="path speeds, times the paper's 0.5 rad/s")
    ap.add_argument("--seed", type=int, default=2027, help="held-out paths (no choice uses it)")
    ap.add_argument("--train-seed", type=int, default=11, help="paths that choose c")
    ap.add_argument("--fractions", type=float, nargs="+", default=(0.8, 0.85, 0.9, 0.95, 1.0),
                    help="plan limits c (u_limits = +-c u_max) tried on the training paths")
    ap.add_argument("--payloads", type=float, nargs="+", default=(0.0, 10.0),
                    help="kg at the wrist of the rolled-out arm (plans: payload-free)")
    ap.add_argument("--waypoints", type=int, default=4)
    ap.add_argument("--duration", type=float, default=2.0, help="s")
    ap.add_argument("--period", type=float, default=0.01, help="controller period, s")
    ap.add_argument("--u-max", type=float, default=1.0, help="valve limit (rad/s at K = 1)")
    ap.add_argument("--extend", type=float, default=0.5,
                    help="s: every plan runs this far past the window along the path (as "
                         "tuning's hydraulic_problem), then is cut to it")
    args = ap.parse_args(argv)
    args.fractions = sorted(set(args.fractions) | {1.0})
    t_start = time.perf_counter()
    plant = mp.hydraulic_plant("hydraulic_arm", site=None, u_max=args.u_max)
    payload_plants = {kg: plant if kg == 0 else mp.hydraulic_plant(
        "hydraulic_arm", site="ee", u_max=args.u_max, payload=kg) for kg in args.payloads}
    n_sub = mp.substeps(args.period, plant.dt)
    roll_fns = {kg: rollout(pl, n_sub) for kg, pl in payload_plants.items()}
    results = {"args": vars(args), "machine": platform.platform()}

    print(f"training paths (seed {args.train_seed}): iLQT per plan limit c (the first call "
          "compiles for minutes) ...", flush=True)
    train = Setup(args, plant, args.train_seed)
    sols, _ = train.solve_all(args.fractions)
    train_rows = train.evaluate(train.plans(sols), rollouts(roll_fns, payload_plants, train))
    chosen = {fb: choose(args, train_rows, fb) for fb in ("P", "K_k")}
    results["training"] = {"choice": {fb: {"c": c, "score_e_max_rad": s}
                                      for fb, (c, s) in chosen.items()},
                           "table": by_speed(args, {f"{kg:g} kg | {k}": v for kg, r in
                                                    train_rows.items() for k, v in r.items()})}
    print("chosen on the training paths:", {fb: c for fb, (c, _) in chosen.items()}, flush=True)

    print(f"held-out paths (seed {args.seed}) ...", flush=True)
    test = Setup(args, plant, args.seed)
    cs = sorted({1.0, *(c for c, _ in chosen.values())}, reverse=True)
    sols, times = test.solve_all(cs)
    plans = test.plans({1.0: sols[1.0]})
    for fb, (c, _) in chosen.items():
        if c != 1.0:
            plans.update(test.plans({c: sols[c]}, feedbacks=(fb,)))
    rolls = rollouts(roll_fns, payload_plants, test)
    rows = test.evaluate(plans, rolls)

    # checks: this rollout against the library's (the (41)-(43) law, the first payload's arm),
    # and iLQT's plan against its rollout (the perfect model: the feedback never acts)
    c0, kg0 = test.laws["linear LQT (41)-(43)"], args.payloads[0]
    cut = mp.AffineController(c0.gains[:, :test.n + 1], c0.feedforward[:, :test.n + 1],
                              args.period)
    lib = jax.jit(jax.vmap(lambda c, q0: mp.rollout(payload_plants[kg0], c, q0)))(
        cut, test.ref[:, 0])
    roll0, x00 = rolls[kg0]
    mine = roll0(*plans["linear LQT (41)-(43)"][:3], x00)
    checks = {"rollout_vs_library_max_abs_rad": float(jnp.max(jnp.abs(mine[0] - lib.q)))}
    if 0.0 in rolls:
        x_plan = rolls[0.0][0](*plans["iLQT c=1, P"][:3], rolls[0.0][1])[2]
        checks["ilqt_plan_vs_rollout_max_abs_rad"] = float(jnp.max(jnp.abs(
            x_plan[:, :, :test.nv] - sols[1.0][0].x[:, :test.n + 1, :test.nv])))
    results["checks"] = checks
    table = {}
    for kg in args.payloads:
        for sp, rws in by_speed(args, rows[kg]).items():
            table.setdefault(sp, {})[f"{kg:g}"] = rws
    results.update(table=table, ilqt_solve_s={f"{c:g}": t for c, t in times.items()},
                   law_controller_s=test.law_s,
                   iterations={f"{c:g}": np.asarray(s[0].iterations).tolist()
                               for c, s in sols.items()},
                   status={f"{c:g}": np.asarray(s[0].status).tolist() for c, s in sols.items()},
                   total_s=time.perf_counter() - t_start)
    for kg in args.payloads:
        print_table(f"held-out, payload {kg:g} kg in the rollout (plans payload-free); "
                    f"{args.paths} paths per speed, N = {test.n} at {args.period * 1e3:g} ms, "
                    f"valve limit {args.u_max:g}", table, f"{kg:g}")
    print(f"\nchecks: {results['checks']}; iLQT solve s per batch of {test.ref.shape[0]}: "
          f"{results['ilqt_solve_s']}, linear laws {test.law_s}; total "
          f"{results['total_s']:.0f} s")
    if args.out:
        save_json(args.out, results)
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
