"""Reproduce the paper's experiments from the library: §5 (Figs 1-3), §6 (Figs 4-7), splines (§7).

``run(out_dir)`` writes PNG figures and one ``paper_metrics.json`` (every number computed from
the simulated signals) and returns the metrics. CPU, float64, well under two minutes.

1. §5: the lines-and-arc reference of Fig. 1 tracked by computed torque with LQT feedforward
   from future references (33)-(38), s = 0, p = 1, q = 1e4, dt = 1 ms.
2. §6: joint 1 of the TR400 (a hydraulic servo (7)-(9), servo bandwidth K Kp = 18.5 rad/s)
   tracking the ±0.5 rad/s saw-tooth under a 100 Hz sampled P controller with the four laws
   (44), (46), (41)-(43) and (47) + full-model h.
3. LQT against Craig's parabolic blends with ideal feedforward on a straight-line path, and on a
   path whose segments are too short for the blends.

Usage: ``lqtjax reproduce --only paper --out results/paper`` (or ``python -m lqtjax.paper.linear``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import lqtjax as lqt
from lqtjax import laws
from lqtjax.files.atomic import save_json
from lqtjax.paper import baseline as baselines
from lqtjax.paper import metrics, plotting
from lqtjax.paths import references as refs

DT = 1e-3  # [s] grid of the off-line computations and of the plant simulation
W5 = lqt.Weights(Q=1e4, P=1.0)  # §5: s = 0, p = 1, q = 1e4
CORNER_MARGIN = 0.3  # [s] "near a corner" in §5 and §7


def _window(t, centre, half):
    return np.abs(t - centre) <= half


# ----------------------------------------------------------------------------- §5


def section5(out_dir: Path, written: list) -> dict:
    """§5 simulation experiment (Figs 1-3)."""
    n_steps = 4500  # 4.5 s: the motion ends at 3.57 s, then the reference holds
    r = refs.lines_and_arcs(DT, n_steps)
    ev = refs.lines_and_arcs_events()
    plant = lqt.systems.double_integrator(2)
    sol = lqt.solve(plant, W5, r, DT, lqt.rest_state(plant, r[0]))
    resp = laws.future_reference_feedforward(r, DT, W5)
    fb = laws.feedback_only(r, DT, W5)
    t, u, y, rr = (np.asarray(a) for a in (resp.t, resp.u, resp.y, r))

    G0 = np.asarray(sol.G[0])
    poles = laws.closed_loop_poles(plant, G0)
    k09 = round(0.9 / DT)
    near = _window(t, ev.corner, CORNER_MARGIN)
    turn = _window(t, ev.corner, 0.5)
    dev = metrics.path_deviation(y, rr[::10])  # polyline at 1 cm spacing (chord error < 3e-5 m)
    err = np.linalg.norm(np.asarray(resp.e), axis=1)
    away = np.asarray(refs.away_from(resp.t, np.asarray(ev), CORNER_MARGIN))
    on_line = ((t > ev.start) & (t < ev.line_to_arc)) | ((t > ev.arc_to_line) & (t < ev.end))
    on_arc = (t > ev.line_to_arc) & (t < ev.arc_to_line)
    acc = np.linalg.norm(u, axis=1)

    written.append(plotting.plot_xy({"reference r": rr}, out_dir / "fig1_reference_xy.png",
                                    title="Fig. 1: reference (R = 0.5 m, ds/dt = 1 m/s)"))
    written.append(plotting.plot_xy({"response": y, "reference": rr},
                                    out_dir / "fig2_response_xy.png",
                                    title="Fig. 2: position, LQT (q = 1e4, p = 1, s = 0)"))
    written.append(plotting.plot_controls(
        t, u, out_dir / "fig3_controls.png", labels=["u_x", "u_y"],
        events=[ev.corner, ev.line_to_arc, ev.arc_to_line, ev.end],
        title="Fig. 3: control variables (feedforward from future r)"))
    return {
        "gains_t0": G0[0, [0, 2]].tolist(),
        "bandwidth_rad_s_eigenvalues": float(np.max(np.abs(poles))),
        "bandwidth_rad_s_minus3db": laws.bandwidth_3db(plant, G0),
        "control_y_at_0p9s": float(u[k09, 1]),
        "control_x_at_0p9s": float(u[k09, 0]),
        "control_y_peak_near_corner": float(np.max(np.abs(u[turn, 1]))),
        "control_y_at_0p9s_fraction_of_peak": float(u[k09, 1] / np.max(np.abs(u[turn, 1]))),
        "feedback_only_control_y_at_0p9s": float(np.asarray(fb.u)[k09, 1]),
        "corner_path_deviation_m": float(dev[near].max()),
        "corner_tracking_error_m": float(err[near].max()),
        "straight_path_deviation_m": float(dev[on_line & away].max()),
        "straight_tracking_error_m": float(err[on_line & away].max()),
        "arc_path_deviation_m": float(dev[on_arc & away].max()),
        "corner_margin_s": CORNER_MARGIN,
        "peak_acceleration": float(acc.max()),
        "peak_acceleration_time_s": float(t[acc.argmax()]),
        "peak_acceleration_near_corner": float(acc[turn].max()),
    }


# ----------------------------------------------------------------------------- §6


def _sawtooth(t_end: float, t_stop: float):
    """The saw-tooth, held at zero from ``t_stop`` (a zero crossing) so the record ends at rest."""
    n_steps = round(t_end / DT)
    r = refs.sawtooth(DT, n_steps, slope=0.5, amplitude=0.5, lead_in=0.5)
    t = DT * np.arange(n_steps + 1)
    return np.where(t[:, None] >= t_stop, 0.0, np.asarray(r))


_FIGS = {  # law -> (file, title)
    "p": ("fig4_p_feedback.png", "Fig. 4: proportional feedback (44)"),
    "velocity_ff": ("fig5_velocity_feedforward.png",
                    "Fig. 5: P feedback + velocity feedforward (46)"),
    "lqt_simplified": ("fig6_lqt_simplified.png",
                       "Fig. 6: P feedback + LQT, simplified model (41)-(43)"),
    "lqt_full": ("fig7_lqt_full_model.png",
                 "Fig. 7: P feedback (47) + LQT h from the full model (7)-(9)"),
}
OSC_WINDOW = 0.75  # [s] after each corner; the last corner (7.5 s) is 1 s before the hold


def section6(out_dir: Path, written: list) -> dict:
    """§6 TR400 joint 1, saw-tooth, four laws (Figs 4-7)."""
    params, rate, slope = laws.TR400_JOINT1, 100.0, 0.5
    r = _sawtooth(10.0, 8.5)
    corners = [c for c in refs.sawtooth_corner_times(8.0, lead_in=0.5)[1:]]  # 1.5, 3.5, 5.5, 7.5
    plant = laws.servo_plant(params)
    lag = slope / params.bandwidth  # (45)
    threshold = 0.1 * lag
    simp = laws.simplified_adjoint(r, DT, params.kp, params.K)
    Ad, Bd = lqt.zoh(plant.A, plant.B, 1.0 / rate)
    sampled_poles = np.log(np.linalg.eigvals(np.asarray(Ad - Bd * params.kp @ plant.D))) * rate
    out = {
        "params": params._asdict(),
        "control_rate_hz": rate,
        "servo_bandwidth_K_Kp": params.bandwidth,
        "simplified_gain_G": float(simp.G[0, 0, 0]),
        "p_loop_poles_sampled": [[float(p.real), float(p.imag)] for p in sampled_poles],
        "ramp_lag_theory_45": lag,
        "sign_change_threshold_rad": threshold,
        "sign_change_threshold_fine_rad": threshold / 3,
        "corners_s": corners,
        "oscillation_window_s": OSC_WINDOW,
        "laws": {},
    }
    for name, law in laws.hydraulic_laws(r, DT, params, control_rate=rate).items():
        s = laws.simulate_sampled(plant, law, r, DT, control_rate=rate)
        m = metrics.sawtooth_metrics(s.t, r, s.e, corners, threshold=threshold, after=OSC_WINDOW)
        m["sign_changes_max_fine"] = max(metrics.corner_oscillations(
            s.t, s.e, corners, threshold=threshold / 3, after=OSC_WINDOW))
        m["peak_valve_command"] = float(np.max(np.abs(np.asarray(s.v))))
        out["laws"][name] = m
        file, title = _FIGS[name]
        written.append(plotting.plot_joint_tracking(
            s.t, r, np.asarray(s.z)[:, 0], out_dir / file, error=s.e, title=title,
            corners=corners, window=(0.0, 9.0)))
    p_rise = out["laws"]["p"]["ramp_error_rising"]
    out["p_lag_relative_to_theory"] = p_rise / lag
    return out


# ----------------------------------------------------------------------------- §7 splines


STRAIGHT = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0], [2.0, 2.0]])  # 1 m segments
SHORT = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.1], [0.2, 0.1], [0.2, 0.2], [0.3, 0.2]])


def spline_comparison(out_dir: Path, written: list) -> dict:
    """LQT vs parabolic blends + ideal feedforward (§1, §7)."""
    speed, n_steps = 1.0, 5000
    # the acceleration LQT itself uses to round these corners sets the blends' limit
    plain = laws.future_reference_feedforward(refs.waypoint_path(STRAIGHT, speed, DT, n_steps),
                                              DT, W5)
    t = np.asarray(plain.t)
    via = np.asarray(refs.waypoint_times(STRAIGHT, speed))
    inner = np.min(np.abs(t[:, None] - via[None, 1:-1]), axis=1) <= 0.5
    a_max = float(np.max(np.abs(np.asarray(plain.u))[inner]))
    spline = baselines.parabolic_blend(STRAIGHT, a_max, DT, n_steps, speed=speed)
    # both round the same straight-line reference: the lines of the blend plan
    lines = baselines.blend_lines(STRAIGHT, a_max, DT, n_steps, speed=speed)
    lq = laws.future_reference_feedforward(lines, DT, W5)
    y, q = np.asarray(lq.y), np.asarray(spline.q)
    dist = np.linalg.norm(y - q, axis=1)
    corners = np.min(np.abs(t[:, None] - via[None, :]), axis=1) <= 0.5
    out = {
        "waypoints": STRAIGHT.tolist(),
        "accel_max": a_max,
        "max_distance_m": float(dist.max()),
        "max_distance_time_s": float(t[dist.argmax()]),
        "max_path_distance_m": float(metrics.path_deviation(y, q).max()),
        "max_distance_away_from_corners_m": float(dist[~corners].max()),
        "lqt_peak_acceleration": float(np.max(np.abs(np.asarray(lq.u)))),
        "spline_peak_acceleration": float(np.max(np.abs(np.asarray(spline.qdd)))),
        "lqt_corner_cut_m": float(metrics.path_deviation(y, STRAIGHT).max()),
        "spline_corner_cut_m": float(metrics.path_deviation(q, STRAIGHT).max()),
    }
    written.append(plotting.plot_xy(
        {"LQT": y, "splines + ideal feedforward": q, "straight lines": STRAIGHT},
        out_dir / "fig8_lqt_vs_spline_xy.png",
        title=f"LQT vs parabolic blends, a_max = {a_max:.2f} m/s²"))
    out["short_segments"] = _short_segments(out_dir, a_max, speed, written)
    return out


def _short_segments(out_dir: Path, a_max: float, speed: float, written: list) -> dict:
    n_steps = 1500
    res = {"waypoints": SHORT.tolist(), "accel_max": a_max}
    try:
        baselines.parabolic_blend(SHORT, a_max, DT, n_steps, speed=speed)
        res["spline_infeasible"] = False
    except baselines.BlendInfeasibleError as err:
        res["spline_infeasible"] = True
        res["spline_error"] = str(err)
        res["spline_violations"] = len(err.violations)
        res["spline_accel_needed"] = max(v.accel_needed for v in err.violations)
    r = refs.waypoint_path(SHORT, speed, DT, n_steps)
    lq = laws.future_reference_feedforward(r, DT, W5)
    u, y = np.asarray(lq.u), np.asarray(lq.y)
    res.update({
        "lqt_peak_acceleration": float(np.max(np.abs(u))),
        "lqt_peak_acceleration_norm": float(np.max(np.linalg.norm(u, axis=1))),
        "lqt_max_jerk": float(np.max(np.abs(np.diff(u, axis=0))) / DT),
        "lqt_max_path_deviation_m": float(metrics.path_deviation(y, SHORT).max()),
        "lqt_final_error_m": float(np.linalg.norm(np.asarray(lq.e)[-1])),
    })
    written.append(plotting.plot_xy(
        {"LQT": y, "reference": np.asarray(r)}, out_dir / "fig9_short_segments_xy.png",
        title="Segments too short for blends: LQT still rounds them"))
    return res


# ----------------------------------------------------------------------------- entry


DEFINITIONS = {
    "section5.bandwidth_rad_s_eigenvalues": "max |eig(A + B G(t0))| of the LQ loop",
    "section5.bandwidth_rad_s_minus3db": "-3 dB frequency of u = G(t0) (x - [r; 0]), r -> y",
    "section5.control_y_at_0p9s_fraction_of_peak": "u_y(0.9 s) / max |u_y| within 0.5 s of "
    "the corner at 1.0 s (u_y is the turn's direction, +y)",
    "section5.*path_deviation_m": "distance from the response to the reference path; corner: "
    "within corner_margin_s of t = 1.0 s; straight / arc: samples on lines / the arc farther "
    "than corner_margin_s from every event (start, corner, transitions, end)",
    "section5.peak_acceleration": "max_t |u(t)| (2-norm); the start (velocity jump at t = 0) "
    "cannot be anticipated",
    "section6.laws.*.ramp_error_*": "mean e = r - q on rising / falling ramps farther than "
    "0.5 s from the corners",
    "section6.laws.*.corner_error_peak": "max |e| within 0.5 s of the corners",
    "section6.laws.*.sign_changes_per_corner": "sign changes of e in [t_c, t_c + "
    "oscillation_window_s] counting only |e| > sign_change_threshold_rad (10% of the lag (45)); "
    "sign_changes_max_fine: the same with sign_change_threshold_fine_rad",
    "splines.max_distance_m": "max_t |y_LQT(t) - q_spline(t)|, LQT given the blend plan's "
    "straight lines (laws.blend_lines) as reference",
    "splines.accel_max": "the blends' acceleration: LQT's peak |u_i| within 0.5 s of the "
    "interior corners of the plain waypoint path",
}


def run(out_dir: Path) -> dict:
    """Run the three experiments; write the PNGs and ``paper_metrics.json`` under ``out_dir``.

    Returns:
        The metrics dict (as written to ``paper_metrics.json``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    written: list[Path] = []  # every section appends the figures it wrote
    with jax.enable_x64(True):
        metrics = {
            "section5": section5(out_dir, written),
            "section6": section6(out_dir, written),
            "splines": spline_comparison(out_dir, written),
        }
    metrics["definitions"] = DEFINITIONS
    metrics["runtime_s"] = time.perf_counter() - start
    metrics["figures"] = [p.name for p in written]
    save_json(out_dir / "paper_metrics.json", metrics)
    return metrics


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/paper"),
                        help="output directory (default results/paper)")
    args = parser.parse_args(argv)
    m = run(args.out)
    print(f"wrote {len(m['figures'])} figures and paper_metrics.json to {args.out} "
          f"in {m['runtime_s']:.1f} s")


if __name__ == "__main__":
    main()
