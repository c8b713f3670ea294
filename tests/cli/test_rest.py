"""``lqtjax generate --end rest`` (the default): every path's exports end at rest on its last
waypoint (issue 18). Checked from the exported samples and the states in trajectories.npz,
with the tolerances as documented (not read from the code); ``--end moving`` against
``lqt.solve`` of the unextended horizon; a window too short; chunks and resume."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax import batch, cli
from lqtjax.files import formats

DT = 5e-3
WAYPOINTS = """path_id,t,a,b
reach,0.0,0.0,0.0
reach,0.3,0.4,-0.2
reach,0.6,0.5,0.3
tap,0.0,0.1,0.1
tap,0.4,0.3,0.1
"""
# the documented tolerances (--help, README, lqtjax.cli.rest): position, speed, acceleration,
# jerk, in L, L/s, L/s^2, L/s^3
TOLERANCES = (1e-3, 1e-3, 1e-2, 1e-1)
ORDER = {"double": 2, "triple": 3, "hydraulic": 2}  # derivatives checked: all but hydraulic jerk
AXES = 2


@pytest.fixture(scope="module")
def waypoints(tmp_path_factory):
    path = tmp_path_factory.mktemp("rest") / "w.csv"
    path.write_text(WAYPOINTS)
    return path


def _run(out, waypoints, capsys, *options):
    argv = ["generate", "--input", str(waypoints), "--out", str(out), "--dt", str(DT), "--x64",
            "--no-progress", *options]
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    return json.loads(captured.out), captured.err


@pytest.fixture(scope="module", params=["triple", "double", "hydraulic"])
def at_rest_run(request, waypoints, tmp_path_factory):
    """One default (--end rest) run per plant, every export."""
    out = tmp_path_factory.mktemp(request.param) / "out"
    argv = ["generate", "--input", str(waypoints), "--out", str(out), "--dt", str(DT), "--x64",
            "--plant", request.param, "--unit", "rad", "--format", "npz,csv,json,ros",
            "--no-progress"]
    assert cli.main(argv) == 0
    return request.param, out


def _derivatives(plant, x, u):
    """Speed, acceleration (and jerk) from the states, blocks (q, q', q'') of AXES each."""
    speed = x[..., AXES:2 * AXES]
    acc = u if plant == "double" else x[..., 2 * AXES:3 * AXES]
    return [speed, acc, u][:ORDER[plant]]  # jerk: the triple integrator's input


def _ratios(y, derivatives, w, L):
    """Per sample, the largest of |y - w|, |y'|, ... (max over the axes) over its tolerance."""
    errors = [y - w, *derivatives]
    return np.max([np.abs(e).max(-1) / (tol * L)
                   for e, tol in zip(errors, TOLERANCES, strict=False)], axis=0)


def test_exports_end_at_rest_on_the_last_waypoint(at_rest_run, waypoints):
    """The last exported sample is at rest within the documented tolerances, its time is the
    reported settle time after the last waypoint, every solved sample from it to the end of
    the window stays at rest, and the sample before it is not (the first such sample)."""
    plant, out = at_rest_run
    table = formats.read_csv(waypoints)
    data = np.load(out / "trajectories.npz")
    summary_times = json.loads((out / "metadata.json").read_text())["settle_time"]
    for b, (pid, path) in enumerate(zip(table.path_ids, table.paths, strict=True)):
        w, L = path.points[-1], np.ptp(path.points, axis=0).max()
        ros = formats.read_table_csv(out / "ros" / f"{pid}.csv")
        own = formats.read_table_csv(out / "paths" / f"{pid}.csv")
        js = json.loads((out / "paths" / f"{pid}.json").read_text())
        assert js["settled"] and js["settle_time"] == summary_times[pid] > 0
        pos = np.stack([ros[f"positions.{a}"] for a in table.axes], -1)
        vel = np.stack([ros[f"velocities.{a}"] for a in table.axes], -1)
        acc = np.stack([ros[f"accelerations.{a}"] for a in table.axes], -1)
        exported = [vel, acc]
        if plant == "triple":
            exported.append(np.stack([own[f"u.u_{a}"] for a in table.axes], -1))  # jerk
        # the last exported sample, from the files alone
        assert _ratios(pos[-1:], [d[-1:] for d in exported], w, L)[0] <= 1.0, (plant, pid)
        # it comes settle_time after the last waypoint (sample round(t / dt))
        t_waypoint = round(path.t[-1] / DT) * DT
        assert ros["time_from_start"][-1] == pytest.approx(t_waypoint + js["settle_time"])
        assert len(ros["time_from_start"]) == len(own["t"]) == data["length"][b]
        # from it to the end of the solved window: at rest, from the states in the npz
        k = len(ros["time_from_start"]) - 1
        x, u, y = data["x"][b], data["u"][b], data["y"][b]
        ratio = _ratios(y, _derivatives(plant, x, u), w, L)
        assert ratio[k:].max() <= 1.0 and ratio[k - 1] > 1.0, (plant, pid)
        assert k + 1 < len(data["t"])  # the window went on past the cut
        np.testing.assert_allclose(pos, y[:k + 1], rtol=0, atol=1e-12)


def test_rest_metadata_and_arrays(at_rest_run):
    plant, out = at_rest_run
    data = np.load(out / "trajectories.npz")
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["end"] == "rest" and meta["unsettled_paths"] == []
    assert list(meta["settle"]["tolerances"].values()) == list(TOLERANCES[:ORDER[plant] + 1])
    np.testing.assert_array_equal(data["path_length"], [121, 81])  # 0.6 s, 0.4 s at 5 ms
    np.testing.assert_array_equal(data["mask"].sum(-1), data["length"])
    assert (data["length"] > data["path_length"]).all() and data["settled"].all()
    np.testing.assert_allclose(data["settle_time"],
                               (data["length"] - data["path_length"]) * DT, atol=1e-12)
    # the reference holds each path's last waypoint to the end of the window
    last = data["reference"][np.arange(2), data["path_length"] - 1]
    np.testing.assert_array_equal(data["reference"][:, -1], last)
    assert len(data["t"]) == 121 + meta["settle"]["window_samples"]  # after the longest path


def test_end_moving_is_the_solve_over_the_paths(waypoints, tmp_path, capsys):
    """--end moving: the trajectories of the unextended horizon, as lqt.solve gives them from
    the waypoints sampled here, and exports that stop at each path's last waypoint."""
    summary, _ = _run(tmp_path / "out", waypoints, capsys, "--plant", "triple", "--unit", "rad",
                      "--end", "moving", "--format", "ros,json")
    table = formats.read_csv(waypoints)
    ref = lqt.waypoints.references(table.paths, DT)
    system = lqt.systems.triple_integrator(AXES)
    r = jnp.asarray(ref.reference)
    sol = lqt.solve(system, lqt.Weights(Q=jnp.array([1e4, 1e4]), P=1.0), r, DT,
                    lqt.rest_state(system, r[:, 0]))
    data = np.load(tmp_path / "out" / "trajectories.npz")
    np.testing.assert_array_equal(data["reference"], ref.reference)
    for name in ("x", "u", "y", "h", "cost"):
        np.testing.assert_allclose(data[name], getattr(sol, name), rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(data["length"], ref.length)
    assert "settle_time" not in data.files and "settle_time" not in summary
    for b, pid in enumerate(table.path_ids):
        ros = formats.read_table_csv(tmp_path / "out" / "ros" / f"{pid}.csv")
        n = ref.length[b]
        assert ros["time_from_start"][-1] == pytest.approx(table.paths[b].t[-1])
        np.testing.assert_allclose(ros["positions.a"], sol.y[b, :n, 0], atol=1e-12)
        assert abs(ros["velocities.a"][-1]) > 1e-2  # moving at its end, as before
        assert "settle_time" not in json.loads(
            (tmp_path / "out" / "paths" / f"{pid}.json").read_text())


def test_window_too_short_warns_per_path(waypoints, tmp_path, capsys):
    out = tmp_path / "out"
    summary, err = _run(out, waypoints, capsys, "--settle-window", "0.05", "--format", "json,ros")
    warned = [line for line in err.splitlines() if "warning:" in line]
    assert len(warned) == 2, err
    for line, pid in zip(warned, ["reach", "tap"], strict=True):
        assert f"path {pid!r} is not at rest on its last waypoint" in line
        assert "--settle-window (now 0.05 s)" in line
    assert summary["unsettled_paths"] == ["reach", "tap"]
    assert summary["settle_time"] == {"reach": None, "tap": None}
    assert len(summary["warnings"]) == 2
    data = np.load(out / "trajectories.npz")
    assert np.isnan(data["settle_time"]).all() and not data["settled"].any()
    for pid in ("reach", "tap"):  # exported to the end of the window, flagged
        js = json.loads((out / "paths" / f"{pid}.json").read_text())
        assert js["settled"] is False and js["settle_time"] is None
        assert len(js["t"]) == len(data["t"])
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["unsettled_paths"] == ["reach", "tap"] and len(meta["settle_warnings"]) == 2


def test_chunked_rest_equals_one_piece_and_resumes(waypoints, tmp_path, capsys):
    """Chunks find the same rest as the one-piece run; a rerun computes nothing; a changed
    settle option is a different run (refused, not mixed)."""
    whole, _ = _run(tmp_path / "whole", waypoints, capsys)
    want = np.load(tmp_path / "whole" / "trajectories.npz")
    argv = ["--chunk-size", "1"]
    summary, _ = _run(tmp_path / "chunked", waypoints, capsys, *argv)
    got = batch.load_results(tmp_path / "chunked")
    for name in ("length", "mask", "path_length", "settled", "settle_time", "x", "u"):
        np.testing.assert_allclose(got[name], want[name], rtol=1e-12, atol=1e-12,
                                   err_msg=name)
    assert summary["settle_time"] == whole["settle_time"]
    stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "chunked" / "chunks").iterdir()}
    _run(tmp_path / "chunked", waypoints, capsys, *argv)  # resume: all finished
    assert {p.name: p.stat().st_mtime_ns
            for p in (tmp_path / "chunked" / "chunks").iterdir()} == stamps
    for changed in (["--settle-window", "1.5"], ["--end", "moving"]):
        code = cli.main(["generate", "--input", str(waypoints), "--out",
                         str(tmp_path / "chunked"), "--dt", str(DT), "--x64", "--no-progress",
                         *argv, *changed])
        err = capsys.readouterr().err
        assert code == 2 and "different settings" in err and "settle" in err, err


def test_settle_options_are_checked(tmp_path, capsys, waypoints):
    for bad, message in ((["--settle-window", "0"], "--settle-window must be a finite number"),
                         (["--settle-window", "1", "--end", "moving"], "needs --end rest")):
        assert cli.main(["generate", "--input", str(waypoints), "--out", str(tmp_path / "o"),
                         *bad]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_help_states_the_tolerances(capsys):
    with pytest.raises(SystemExit):
        cli.main(["generate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for tol in ("position within 1e-3 L", "speed 1e-3 L/s", "acceleration 1e-2 L/s^2",
                "jerk 1e-1 L/s^3"):
        assert tol in text
