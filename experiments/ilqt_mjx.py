"""iLQT through MJX beside computed-torque LQT + inverse dynamics, on held-out paths.

Held-out paths: random joint-space waypoint polylines (``lqt.references.random_waypoint_paths``,
seed ``--seed``; nothing is tuned on them), ``--duration`` s at a ``--period`` controller, on the
2-link arm (``--arm hydraulic_arm``: the 3-joint arm with gravity, under torque control). The
arm steps at its model's 1 ms; a plan step holds its command for ``period / 1 ms`` steps.

- ``CT-LQT``: ``lqt.solve(method="discrete")`` on the double integrator (3)-(4) (weights ``Q``
  on the joint positions, ``P`` on the accelerations), tracked by the computed-torque law
  ``tau = M(q) (G_k y_k + f_k) + b(q, q')`` recomputed every 1 ms (``lqtjax.mjx.plants``).
- ``iLQT``: ``lqt.ilqt`` on ``lqtjax.mjx.ilqt.torque_step`` (``mjx.step`` with the torques held
  over the period), warm-started by ``lqtjax.mjx.ilqt.warm_start`` (inverse dynamics of the
  CT-LQT plan), weights ``dt Q`` on the joint positions and ``dt P_tau`` on the torques with
  ``P_tau = Mbar^-T P Mbar^-1``, ``Mbar = M`` at the centre of the waypoint box: the CT cost's
  acceleration weight carried to torques where the arm is linear. Its rollout applies
  ``u_k + K_k (x_k - xbar_k)`` (the last LQ step's local feedback), held.

Both are rolled out here (a ``lax.scan`` of ``mjx.step``, 1 ms), with ``--tau-max`` clipping in
part (b); every number below comes from those rollouts, none from the optimisers: the RMS and
largest joint tracking error at the samples, the RMS torque, the largest demanded
``|tau| / tau_max`` and the share of 1 ms steps that saturate, and both costs on each rollout:
``J_acc`` (CT-LQT's, accelerations ``(q'_{j+1} - q'_j) / 1 ms``) and ``J_tau`` (iLQT's), each
``period/2 sum_k e_k'Q e_k`` plus the effort term on the 1 ms grid. (b) repeats both with the
effort weights (``P`` of CT-LQT, ``P_tau`` of iLQT) scaled by ``--effort-scales``; the costs there
are those of the unscaled weights. Prints tables, writes JSON::

    python experiments/ilqt_mjx.py [--out results/ilqt_mjx.json] [--paths 4] [--arm two_link]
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
from lqtjax.core.solve import feedforward  # noqa: E402
from lqtjax.files.atomic import save_json  # noqa: E402
from lqtjax.mjx import control as mc  # noqa: E402
from lqtjax.mjx import ilqt as mi  # noqa: E402
from lqtjax.mjx import plants as mp  # noqa: E402
from lqtjax.mjx import torque_limits as TL  # noqa: E402

#: as experiments/torque_limits.py: waypoint box centre [rad], half-width, speed, limits [N m]
ARMS = {"two_link": dict(center=(0.3, 1.2), tau_max=(25.0, 6.0), extent=0.8, speed=1.5),
        "hydraulic_arm": dict(center=(0.0, 0.5, -0.5), tau_max=(60.0, 450.0, 150.0),
                              extent=0.5, speed=1.0)}


def rollout(plant, law, x0, n, n_sub, tau_max):
    """One path: ``n`` samples of ``n_sub`` 1 ms ``mjx.step``s, ``tau = clip(law(k, x_k, x))``.

    Returns ``(x_samples (n+1, 2nv), demanded tau (n n_sub, nv), applied tau, x (n n_sub, 2nv))``.
    """
    step = mi.torque_step(plant)  # one mjx.step

    def sample(x, k):
        def sub(x, _):
            tau = law(k, xs, x)
            applied = jnp.clip(tau, -tau_max, tau_max)
            return step(x, applied), (tau, applied, x)

        xs = x
        x, outs = jax.lax.scan(sub, x, None, length=n_sub)
        return x, (xs, *outs)

    xN, (xs, tau, applied, xsub) = jax.lax.scan(sample, x0, jnp.arange(n))
    flat = lambda a: a.reshape(-1, a.shape[-1])  # noqa: E731
    return jnp.concatenate([xs, xN[None]]), flat(tau), flat(applied), flat(xsub)


def ct_law(plant, G, f):
    """Computed torque: ``a = G_k x_k + f_k`` held, ``tau = M(q) a + b(q, q')`` every 1 ms."""
    nv = plant.model.nv

    def law(k, xs, x):
        M, b = TL.mass_and_bias(plant, x[:nv], x[nv:])
        return M @ (G[k] @ xs + f[k]) + b

    return law


def ilqt_law(u, K, xbar):
    return lambda k, xs, x: u[k] + K[k] @ (xs - xbar[k])


def metrics(plant, roll, ref, args, W, P_tau, tau_max):
    """Numbers of one batch of rollouts (B paths); costs as in the module docstring."""
    xs, tau, applied, xsub = (np.asarray(a) for a in roll)
    nv, h = plant.model.nv, plant.dt
    e = xs[..., :nv] - np.asarray(ref)
    qd = np.concatenate([xsub[..., nv:], xs[:, -1:, nv:]], axis=1)
    acc = np.diff(qd, axis=1) / h
    track = 0.5 * args.period * W.Q * np.sum(e[:, :-1] ** 2, axis=(1, 2))
    J_acc = track + 0.5 * h * W.P * np.sum(acc**2, axis=(1, 2))
    J_tau = track + 0.5 * h * np.einsum("bji,ik,bjk->b", applied, P_tau, applied)
    err = np.sqrt(np.sum(e**2, -1))
    return dict(e_rms=np.sqrt(np.mean(err**2, -1)), e_max=err.max(-1),
                tau_rms=np.sqrt(np.mean(applied**2, axis=1)),
                ratio=np.max(np.abs(tau) / tau_max, axis=(1, 2)),
                saturated=np.mean(np.any(np.abs(tau) > tau_max, -1), -1),
                J_acc=J_acc, J_tau=J_tau)


def summary(m):
    """Means over the paths (max for the ratio), as plain floats / lists."""
    out = {}
    for k, v in m.items():
        v = np.asarray(v)
        out[k] = (float(v.max()) if k == "ratio" else
                  (v.mean(0).tolist() if v.ndim > 1 else float(v.mean())))
    return out


def print_table(title, rows):
    print(f"\n{title}")
    print(f"{'method':<22}{'e_rms mrad':>11}{'e_max mrad':>11}{'tau_rms N m':>24}"
          f"{'max|tau|/lim':>13}{'sat %':>7}{'J_acc':>10}{'J_tau':>10}{'iters':>7}")
    for name, r in rows.items():
        t = " ".join(f"{v:.2f}" for v in r["tau_rms"])
        it = r.get("iterations", "")
        print(f"{name:<22}{1e3 * r['e_rms']:>11.3f}{1e3 * r['e_max']:>11.3f}{t:>24}"
              f"{r['ratio']:>13.2f}{100 * r['saturated']:>7.1f}{r['J_acc']:>10.4g}"
              f"{r['J_tau']:>10.4g}{it!s:>7}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/ilqt_mjx.json")
    ap.add_argument("--arm", default="two_link", choices=sorted(ARMS))
    ap.add_argument("--paths", type=int, default=4)
    ap.add_argument("--seed", type=int, default=2027, help="held-out paths (no tuning uses it)")
    ap.add_argument("--waypoints", type=int, default=3)
    ap.add_argument("--duration", type=float, default=1.5, help="s")
    ap.add_argument("--period", type=float, default=0.01, help="plan step, s")
    ap.add_argument("--q", type=float, default=1e5, help="Q per joint (P = 1 on accelerations)")
    ap.add_argument("--tau-max", type=float, nargs="+", help="N m per joint (default per arm)")
    ap.add_argument("--effort-scales", type=float, nargs="*", default=(1.0, 4.0, 16.0, 64.0),
                    help="(b): both with the effort weight (P, P_tau) times these")
    args = ap.parse_args(argv)
    arm = ARMS[args.arm]
    tau_max = np.asarray(arm["tau_max"] if args.tau_max is None else args.tau_max)
    plant = mp.computed_torque_plant(args.arm, site=None)
    nv, n_sub = plant.model.nv, mp.substeps(args.period, plant.dt)
    n = round(args.duration / args.period)
    ref = lqt.references.random_waypoint_paths(
        jax.random.key(args.seed), args.paths, args.waypoints, nv, args.period, n,
        speed=arm["speed"], extent=arm["extent"], center=jnp.asarray(arm["center"]))
    x0 = jnp.concatenate([ref[:, 0], jnp.zeros_like(ref[:, 0])], -1)
    W = lqt.Weights(Q=args.q, P=1.0)

    t0 = time.perf_counter()
    sol = lqt.solve(mc.tracking_system(plant), W, ref, args.period, x0, method="discrete")
    tau0 = mi.warm_start(plant, sol.x, sol.u)
    jax.block_until_ready(tau0)
    t_ct = time.perf_counter() - t0
    Mbar = TL.mass_and_bias(plant, jnp.asarray(arm["center"], float), jnp.zeros(nv))[0]
    Minv = np.linalg.inv(np.asarray(Mbar))
    P_tau = W.P * Minv.T @ Minv
    step = mi.torque_step(plant, args.period)
    D = mi.joint_output(plant)

    def run_ilqt(scale, tau_init):
        Wt = lqt.Weights(Q=args.period * args.q, P=args.period * scale * P_tau, S=None)
        t0 = time.perf_counter()
        s = lqt.ilqt(step, Wt, ref, x0, tau_init, output=D)
        jax.block_until_ready(s.u)
        return s, time.perf_counter() - t0

    roll = jax.jit(jax.vmap(partial_rollout(plant, n, n_sub), in_axes=(0, 0, (0, 0, None))))
    free = jnp.full(nv, jnp.inf)
    G, f = sol.G, feedforward(sol)
    ct_roll = jax.jit(jax.vmap(lambda f, x0, lim: rollout(plant, ct_law(plant, G, f), x0, n,
                                                          n_sub, lim), in_axes=(0, 0, None)))
    results = {"args": vars(args), "machine": platform.platform(), "P_tau": P_tau.tolist(),
               "tau_max": tau_max.tolist()}
    # the experiment's rollout of the CT law against the library's (lqtjax.mjx.plants.rollout)
    out_ct = ct_roll(f, x0, free)
    lib = jax.vmap(lambda f, x0: mp.rollout(plant, mp.AffineController(G, f, args.period),
                                            x0[:nv], x0[nv:]))(f, x0)
    check = float(jnp.max(jnp.abs(lib.q[:, ::n_sub] - out_ct[0][..., :nv])))
    results["ct_rollout_vs_library_max_abs_rad"] = check
    print(f"CT rollout here vs lqtjax.mjx.plants.rollout: max |dq| = {check:.2e} rad")

    s1, t_first = run_ilqt(1.0, tau0)
    s1, t_il = run_ilqt(1.0, tau0)
    rows_a = {"CT-LQT + ID": summary(metrics(plant, out_ct, ref, args, W, P_tau, tau_max)),
              "iLQT (P_tau)": summary(metrics(plant, roll(s1.u, x0, (s1.K, s1.x, free)), ref,
                                              args, W, P_tau, tau_max))}
    rows_a["iLQT (P_tau)"].update(iterations=np.asarray(s1.iterations).tolist(),
                                  status=np.asarray(s1.status).tolist())
    rows_a["warm start (open loop)"] = summary(metrics(
        plant, roll(tau0, x0, (jnp.zeros_like(s1.K), sol.x[:, :n], free)), ref, args, W,
        P_tau, tau_max))
    du = float(jnp.max(jnp.abs(s1.u - tau0)) / jnp.max(jnp.abs(tau0)))
    results["a"] = dict(rows=rows_a, ilqt_first_call_s=t_first, ilqt_s=t_il, ct_plan_s=t_ct,
                        max_rel_torque_difference=du)
    print_table(f"(a) perfect model, no limits ({args.arm}, {args.paths} paths, N = {n}; "
                f"iLQT {t_il:.2f} s per batch, first call {t_first:.1f} s)", rows_a)
    print(f"max |tau_iLQT - tau_CT| / max |tau_CT| = {du:.3f}")

    rows_b, lim = {}, jnp.asarray(tau_max, float)
    for scale in args.effort_scales:
        Wc = lqt.Weights(Q=args.q, P=scale * W.P)
        sc = sol if scale == 1.0 else lqt.solve(mc.tracking_system(plant), Wc, ref, args.period,
                                                x0, method="discrete")
        roll_c = jax.jit(jax.vmap(lambda f, x0, lim, sc=sc: rollout(
            plant, ct_law(plant, sc.G, f), x0, n, n_sub, lim), in_axes=(0, 0, None)))
        rows_b[f"CT-LQT + ID (P x {scale:g})"] = summary(metrics(
            plant, roll_c(feedforward(sc), x0, lim), ref, args, W, P_tau, tau_max))
        # warm start: the CT-LQT plan of the same scale
        s, _ = run_ilqt(scale, mi.warm_start(plant, sc.x, sc.u)) if scale != 1.0 else (s1, 0.0)
        r = summary(metrics(plant, roll(s.u, x0, (s.K, s.x, lim)), ref, args, W, P_tau,
                            tau_max))
        r.update(iterations=np.asarray(s.iterations).tolist(),
                 status=np.asarray(s.status).tolist())
        rows_b[f"iLQT (P_tau x {scale:g})"] = r
    results["b"] = dict(rows=rows_b)
    print_table(f"(b) torques clipped at {tau_max.tolist()} N m in the rollout", rows_b)
    if args.out:
        save_json(args.out, results)
        print(f"\nwrote {args.out}")


def partial_rollout(plant, n, n_sub):
    """``f(u (n, nv), x0, (K, xbar, tau_max))``: the iLQT law's rollout of one path."""
    def f(u, x0, extra):
        K, xbar, lim = extra
        return rollout(plant, ilqt_law(u, K, xbar), x0, n, n_sub, lim)

    return f


if __name__ == "__main__":
    main()
