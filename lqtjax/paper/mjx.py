"""The paper's experiments on MuJoCo (MJX) arms: §5 on a 2-link arm, §6 on a hydraulic arm.

``run(out_dir)`` writes PNG figures and ``mjx_metrics.json`` (every number computed from the
rollouts) and returns the metrics. CPU, float64, about a minute.

1. §5: the lines-and-arc reference (``mjx_models.two_link_path``: R = 0.5 m, ds/dt = 1 m/s, the
   corner at 1 s, placed in the arm's workspace) tracked in task space by computed torque with
   the LQT law (34) of ``lqt.solve`` (q = 1e4, p = 1, s = 0, the exact zero-order-hold problem
   of the 1 kHz controller), beside the ideal linear result: Figs 2 and 3 redrawn from the
   rollout, with the matched arm and with a payload of 20% of the arm's mass (1 kg at the end
   effector) that the controller's model does not know.
2. §6: the hydraulic 3-joint arm under independent joint control at 100 Hz: the ±0.5 rad/s
   saw-tooth on joint 1 while joints 2 and 3 follow smooth references of their own, for the
   four laws (44), (46), (41)-(43), (47) + full-model h; against the decoupled linear prediction
   (each joint its own third-order model (7)-(9)), which ignores the coupling, gravity and the
   configuration-dependent inertia. A control run with joints 2 and 3 held shows how much of
   the difference is the coupling.

Usage: ``lqtjax reproduce --only mjx --out results/mjx`` (or ``python -m lqtjax.paper.mjx``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import lqtjax as lqt
from lqtjax import laws
from lqtjax.files.atomic import save_json
from lqtjax.mjx import control as mc
from lqtjax.mjx import models as mjx_models
from lqtjax.mjx import plants as mp
from lqtjax.paper import metrics, plotting
from lqtjax.paths import references as refs

DT = 1e-3  # [s] plant step; also the §5 controller period
W5 = lqt.Weights(Q=1e4, P=1.0)  # §5: s = 0, p = 1, q = 1e4
PAYLOAD_FRACTION = 0.2  # of the arm's mass (3 kg + 2 kg), at the end effector
PERIOD6 = 1e-2  # [s] the TR400's 100 Hz controller
CORNER_MARGIN = 0.3  # [s] "near the corner" in §5


def _errors(e: np.ndarray) -> dict:
    """max and RMS of the error norm per sample (``e``: ``(N+1, k)`` or ``(N+1,)``)."""
    n = np.linalg.norm(np.reshape(e, (len(e), -1)), axis=1)
    return {"max": float(n.max()), "rms": float(np.sqrt(np.mean(n**2)))}


def _timed(f, *args, repeat: int = 3):
    """``f(*args)`` once to compile, then the best wall time of ``repeat`` calls."""
    out = jax.block_until_ready(f(*args))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return out, best


# ----------------------------------------------------------------------------- §5


def section5(out_dir: Path, written: list) -> dict:
    """§5 on the MJX 2-link arm, task-space computed torque (Figs 2 and 3)."""
    n = 4000  # 4 s; the motion ends at 3.07 s
    r = mjx_models.two_link_path(DT, n)
    ev = refs.lines_and_arcs_events(**{k: v for k, v in mjx_models.TWO_LINK_PATH.items()
                                       if k != "start"})
    q0 = mjx_models.two_link_ik(r[0])
    payload = PAYLOAD_FRACTION * 5.0
    plants = {
        "matched": mp.computed_torque_plant("two_link", space="task", dt=DT),
        "payload": mp.computed_torque_plant("two_link", space="task", payload=payload, dt=DT),
    }
    track = jax.jit(mc.lqt_track, static_argnames=("period", "method", "horizon"))
    t = DT * np.arange(n + 1)
    rr = np.asarray(r)
    near = np.abs(t - ev.corner) <= CORNER_MARGIN
    out, runs = {"payload_kg": payload, "reference_box_m": [rr.min(0).tolist(),
                                                           rr.max(0).tolist()]}, {}
    for name, plant in plants.items():
        (sol, ro), wall = _timed(lambda p: track(p, W5, r, q0, period=DT), plant)
        p, y, u = np.asarray(ro.p[:, :2]), np.asarray(sol.y), np.asarray(ro.u)
        runs[name] = (p, u)
        out[name] = {
            "tracking_error_m": _errors(p - rr),
            "corner_tracking_error_max_m": float(np.linalg.norm(p - rr, axis=1)[near].max()),
            "deviation_from_ideal_m": _errors(p - y),
            "control_deviation_from_ideal": _errors(u - np.asarray(sol.u)),
            "peak_control": float(np.abs(u).max()),
            "peak_torque_Nm": float(np.abs(np.asarray(ro.tau)).max()),
            "min_abs_sin_q2": float(np.abs(np.sin(np.asarray(ro.q[:, 1]))).min()),
            "rollout_wall_s": wall,
        }
    out["ideal_linear"] = {"tracking_error_m": _errors(y - rr),
                           "corner_tracking_error_max_m":
                               float(np.linalg.norm(y - rr, axis=1)[near].max()),
                           "peak_control": float(np.abs(np.asarray(sol.u)).max())}
    out["rollout_wall_s_per_step"] = out["matched"]["rollout_wall_s"] / n
    _figures5(out_dir, written, t, rr, y, np.asarray(sol.u), runs, ev)
    return out


def _figures5(out_dir, written, t, r, y, u_ideal, runs, ev):
    fig, (ax,) = plotting.figure(1, sharex=False, figsize=(5.5, 5.0))
    ax.plot(r[:, 0], r[:, 1], ":", color="0.4", lw=1.2, label="reference r")
    ax.plot(y[:, 0], y[:, 1], "-", lw=2.4, alpha=0.5, label="ideal linear (lqt.solve)")
    ax.plot(*runs["matched"][0].T, "--", lw=1.2, label="MJX, matched")
    ax.plot(*runs["payload"][0].T, "-", lw=1.0, label="MJX, unknown 1 kg payload")
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
           title="Fig. 2 (MJX): xy response, task-space computed torque")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    written.append(plotting.save(fig, out_dir / "fig2_mjx_xy.png"))
    fig, axes = plotting.figure(2, sharex=False, figsize=(6.5, 5.5))
    for i, ax in enumerate(axes):
        ax.plot(t, u_ideal[:, i], "-", lw=2.4, alpha=0.5, label="ideal linear")
        ax.plot(t, runs["matched"][1][:, i], "--", lw=1.2, label="MJX, matched")
        ax.plot(t, runs["payload"][1][:, i], "-", lw=1.0, label="MJX, payload")
        for e in (ev.corner, ev.line_to_arc, ev.arc_to_line, ev.end):
            ax.axvline(e, color="0.6", lw=0.8, ls=":")
        ax.set_ylabel(f"u_{'xy'[i]} [m/s²]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Fig. 3 (MJX): control variables (feedforward from future r)")
    axes[1].set_xlabel("t [s]")
    written.append(plotting.save(fig, out_dir / "fig3_mjx_controls.png"))


# ----------------------------------------------------------------------------- §6


def joint_references(t: np.ndarray) -> np.ndarray:
    """``(N+1, 3)``: the saw-tooth on joint 1 (held at 0 from 8.5 s), smooth bumps on 2 and 3."""
    n = len(t) - 1
    saw = np.asarray(refs.sawtooth(DT, n, slope=0.5, amplitude=0.5, lead_in=0.5))[:, 0]

    def bump(t0, t1, a):
        s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
        return a * 0.5 * (1.0 - np.cos(2.0 * np.pi * s))

    return np.stack([np.where(t >= 8.5, 0.0, saw), bump(0.5, 8.5, 0.6), -bump(1.0, 7.0, 0.8)], -1)


def _decoupled(ctrl, r):
    """Each joint on its own (7)-(9) under its own law: ``laws.simulate_sampled`` per joint."""
    z = []
    for i, s in enumerate(mp.TR400_JOINTS):
        law = laws.SampledLaw(ctrl.gains[0, i : i + 1, i : i + 1], ctrl.feedforward[:, i : i + 1])
        x0 = jnp.array([r[0, i], 0.0, 0.0])
        z.append(laws.simulate_sampled(laws.servo_plant(s), law, r[:, i : i + 1], DT,
                                       control_rate=1 / PERIOD6, x0=x0).z[:, 0])
    return np.stack(z, -1)


def section6(out_dir: Path, written: list) -> dict:
    """§6 on the MJX hydraulic arm: saw-tooth on joint 1, joints 2 and 3 moving, four laws."""
    n = 10_000
    t = DT * np.arange(n + 1)
    r = joint_references(t)
    held = r * np.array([1.0, 0.0, 0.0])  # control run: joints 2 and 3 stay at 0
    plant = mp.hydraulic_plant("hydraulic_arm", dt=DT)  # servos TR400_JOINTS at diag M(0)
    roll = jax.jit(mp.rollout)
    corners = list(refs.sawtooth_corner_times(8.0, lead_in=0.5)[1:])  # 1.5, 3.5, 5.5, 7.5
    lag = 0.5 / mp.TR400_JOINTS[0].bandwidth  # (45)
    out = {"servos": [s._asdict() for s in mp.TR400_JOINTS], "control_rate_hz": 1 / PERIOD6,
           "ramp_lag_theory_45_rad": lag, "corners_s": corners, "laws": {}}
    runs = {}
    for name in mc.SERVO_LAWS:
        ctrl = mc.servo_controller(plant, r, mp.TR400_JOINTS, name, period=PERIOD6)
        ro, wall = _timed(roll, plant, ctrl, r[0])
        q, pred = np.asarray(ro.q), _decoupled(ctrl, r)
        ctrl_h = mc.servo_controller(plant, held, mp.TR400_JOINTS, name, period=PERIOD6)
        q_h = np.asarray(roll(plant, ctrl_h, held[0]).q)
        pred_h = _decoupled(ctrl_h, held)
        m = metrics.sawtooth_metrics(t, r[:, 0], r[:, 0] - q[:, 0], corners, threshold=0.1 * lag,
                                  after=0.75)
        out["laws"][name] = {
            "equations": mc.SERVO_LAWS[name],
            "joint_tracking_error_rad": [_errors(r[:, i] - q[:, i]) for i in range(3)],
            "decoupled_prediction_error_rad": [_errors(r[:, i] - pred[:, i]) for i in range(3)],
            "coupling_q_minus_prediction_rad": [_errors(q[:, i] - pred[:, i]) for i in range(3)],
            "joints_2_3_held": {
                "joint1_tracking_error_rad": _errors(held[:, 0] - q_h[:, 0]),
                "joint1_q_minus_prediction_rad": _errors(q_h[:, 0] - pred_h[:, 0]),
            },
            "joint1_sawtooth": m,
            "peak_valve_command": np.abs(np.asarray(ro.u)).max(0).tolist(),
            "rollout_wall_s": wall,
        }
        runs[name] = (q, pred)
    out["rollout_wall_s_per_step"] = min(v["rollout_wall_s"] for v in out["laws"].values()) / n
    _figures6(out_dir, written, t, r, runs, corners)
    return out


_TITLES6 = {
    "p": ("fig4_mjx_p_feedback.png", "Fig. 4 (MJX): P feedback (44)"),
    "velocity_ff": ("fig5_mjx_velocity_ff.png", "Fig. 5 (MJX): P + velocity feedforward (46)"),
    "lqt_simplified": ("fig6_mjx_lqt_simplified.png",
                       "Fig. 6 (MJX): P + LQT, simplified model (41)-(43)"),
    "lqt_full": ("fig7_mjx_lqt_full.png", "Fig. 7 (MJX): P (47) + LQT h of the full model"),
}


def _figures6(out_dir, written, t, r, runs, corners):
    for name, (q, pred) in runs.items():
        file, title = _TITLES6[name]
        fig, (a0, a1, a2) = plotting.figure(3, sharex=False, figsize=(6.5, 7.5))
        a0.plot(t, r[:, 0], ":", color="0.3", lw=1.2, label="reference r1")
        a0.plot(t, q[:, 0], "-", lw=1.3, label="MJX arm q1")
        a0.plot(t, pred[:, 0], "--", lw=1.1, label="decoupled (7)-(9) prediction")
        a0.set_ylabel("joint 1 [rad]")
        a1.plot(t, r[:, 0] - q[:, 0], "-", lw=1.2, label="MJX arm")
        a1.plot(t, r[:, 0] - pred[:, 0], "--", lw=1.1, label="decoupled prediction")
        a1.set_ylabel("e1 = r1 - q1 [rad]")
        for i in (1, 2):
            a2.plot(t, r[:, i] - q[:, i], "-", lw=1.2, label=f"e{i + 1}, MJX arm")
            a2.plot(t, r[:, i] - pred[:, i], "--", lw=1.0, label=f"e{i + 1}, decoupled")
        a2.set(ylabel="joints 2, 3 [rad]", xlabel="t [s]")
        for ax in (a0, a1, a2):
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
            for c in corners:
                ax.axvline(c, color="0.6", lw=0.8, ls=":")
        a0.set_title(title)
        written.append(plotting.save(fig, out_dir / file))


# ----------------------------------------------------------------------------- entry point


def run(out_dir: Path) -> dict:
    """Run both experiments; write the figures and ``mjx_metrics.json`` into ``out_dir``."""
    jax.config.update("jax_enable_x64", True)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0, written = time.perf_counter(), []
    metrics = {"dt_s": DT, "backend": jax.default_backend(),
               "section5": section5(out_dir, written)}
    metrics["section6"] = section6(out_dir, written)
    metrics["runtime_s"] = time.perf_counter() - t0
    metrics["figures"] = [p.name for p in written]
    save_json(out_dir / "mjx_metrics.json", metrics)
    return metrics


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/mjx"))
    m = run(ap.parse_args(argv).out)
    print(json.dumps({k: m[k] for k in ("runtime_s", "figures")}, indent=2))


if __name__ == "__main__":
    main()
