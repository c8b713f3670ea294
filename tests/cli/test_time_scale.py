"""``lqtjax generate --time-scale``: waypoints timed too fast for the limits are slowed per
segment; the written trajectories are checked against the limits by finite differences of
the written samples and against the waypoints' polyline by a distance computed here."""

import json

import numpy as np
import pytest

from lqtjax import cli
from lqtjax.files import formats
from lqtjax.paths import waypoints

VMAX, AMAX, JMAX, DEV, DT = 1.0, 3.0, 30.0, 0.05, 0.1
# "fast" crosses 0.5 m in 0.25 s to a corner (vmax 1 needs more than 0.5 s): as timed, the
# limited path lags and cuts the corner; "easy" is slow throughout and ends first (the batch
# horizon: 3 x 2.25 s)
CSV = """path_id,t,x,y
fast,0,0,0
fast,0.25,0.5,0
fast,1.25,0.5,0.5
fast,2.25,0.2,0.5
easy,0,0,0
easy,1,0.2,0
easy,2,0.2,0.2
"""


def _polyline_distance(y, w):
    """max over the points y (K, p) of the distance to the polyline through w (W, p)."""
    a, d = w[:-1], np.diff(w, axis=0)
    dd = np.maximum((d * d).sum(-1), 1e-300)
    t = np.clip(((y[:, None] - a) * d).sum(-1) / dd, 0, 1)
    return np.sqrt(((y[:, None] - a - t[..., None] * d) ** 2).sum(-1)).min(1).max()


def _args(src, out, *extra):
    return ["generate", "--input", str(src), "--out", str(out), "--dt", str(DT), "--plant",
            "triple", "--q", "1e3", "--p", "1e-3", "--x64", "--no-progress", "--end", "moving",
            "--vmax", str(VMAX), "--amax", str(AMAX), "--jmax", str(JMAX),
            "--max-deviation", str(DEV), "--format", "npz,json", *extra]


def test_time_scale_makes_fast_waypoints_feasible(tmp_path, capsys):
    src = tmp_path / "fast.csv"
    src.write_text(CSV)
    # as timed, the fast path cuts its corner: reported, exit 3, the fix named
    assert cli.main(_args(src, tmp_path / "asis")) == 3
    cap = capsys.readouterr()
    assert "1 of 2 paths not feasible (deviation above the bound): fast" in cap.err
    assert "add --time-scale" in cap.err
    assert json.loads(cap.out)["paths_with_limits"]["deviate"] == 1
    # slowed per segment: every path feasible
    out = tmp_path / "slowed"
    assert cli.main(_args(src, out, "--time-scale", "3")) == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    assert summary["not_feasible"] == {}
    assert summary["paths_with_limits"] == {"paths": 2, "feasible": 2, "slowed": 1,
                                            "deviate": 0, "failed": 0}
    assert "2 paths with limits: 2 feasible, 1 slowed" in cap.err
    got = np.load(out / "trajectories.npz")
    table = formats.read_csv(src)
    ts = summary["time_scale"]
    assert ts["slowed_paths"] == ["fast"]
    for b, (pid, path) in enumerate(zip(table.path_ids, table.paths, strict=True)):
        n = int(got["length"][b])
        y = got["y"][b]
        # the limits on finite differences of the written positions (the third difference
        # averages the jerk, the second the acceleration; the velocity exceeds its sample
        # values between samples by at most jmax dt^2 / 8)
        for order, bound in ((3, JMAX), (2, AMAX), (1, VMAX + JMAX * DT**2 / 8)):
            assert np.abs(np.diff(y, n=order, axis=0)).max() / DT**order <= bound * 1.001
        assert _polyline_distance(y, path.points) <= DEV
        np.testing.assert_allclose(got["deviation"][b], _polyline_distance(y, path.points),
                                   rtol=1e-6)
        # the retimed waypoint times from the factors, the arrival at rest from there
        s, tp = ts["factors"][pid], np.array(ts["waypoint_times"][pid])
        want = np.concatenate([[path.t[0]], path.t[0] + np.cumsum(s * np.diff(path.t))])
        np.testing.assert_allclose(tp, want, rtol=1e-12)
        assert ts["duration"][pid] == pytest.approx(tp[-1] - tp[0])
        assert n == int(np.ceil(tp[-1] / DT - 1e-9)) + 1
        assert np.abs(y[n - 1:] - path.points[-1]).max() <= 2e-3
        np.testing.assert_allclose(got["time_scale"][b, :len(s)], s)
        js = json.loads((out / "paths" / f"{pid}.json").read_text())
        assert js["time_scale"] == s and js["duration"] == ts["duration"][pid]
        assert len(js["t"]) == n
        # the written reference: the retimed waypoints' straight lines on the shared grid
        np.testing.assert_allclose(got["reference"][b], waypoints.sample(
            tp, path.points, DT, len(got["t"]) - 1), atol=1e-12)
    # the fast first segment is slowed most, and the whole path less than by one factor
    fast = ts["factors"]["fast"]
    assert fast[0] == max(fast) > fast[-1]
    assert ts["duration"]["fast"] < 0.9 * ts["one_factor_per_path"]["fast"] * 2.25
    assert ts["factors"]["easy"] == [1.0, 1.0]
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["time_scale"] == ts


def test_a_path_that_ends_short_of_its_last_waypoint_deviates(tmp_path, capsys):
    """Straight 3 m in 2.25 s at vmax 1 (--end moving): the limited path stays on the line
    (no corner to cut) but ends about a metre short of its last waypoint; not feasible."""
    src = tmp_path / "short.csv"  # the shapes of CSV (2 paths, 2.25 s): the same compiles
    src.write_text("path_id,t,x,y\nshort,0,0,0\nshort,2.25,3,0\n"
                   + "\n".join(CSV.splitlines()[-3:]) + "\n")
    assert cli.main(_args(src, tmp_path / "out")) == 3
    cap = capsys.readouterr()
    assert "1 of 2 paths not feasible (deviation above the bound): short" in cap.err
    dev = json.loads(cap.out)["deviation"]
    got = np.load(tmp_path / "out" / "trajectories.npz")
    end = np.linalg.norm(got["y"][0, -1] - [3.0, 0.0])
    assert end > 0.5 and dev["short"] == pytest.approx(end, rel=1e-6)
    assert _polyline_distance(got["y"][0], np.array([[0.0, 0.0], [3.0, 0.0]])) < 1e-6
    assert dev["easy"] <= DEV


def test_time_scale_bad_input(tmp_path, capsys):
    src = tmp_path / "w.csv"
    src.write_text(CSV)
    for extra, message in ((["--time-scale", "0.5"], "--time-scale S_MAX (the largest "
                            "slow-down factor) must be a number >= 1, got 0.5"),
                           (["--time-scale", "2", "--chunk-size", "1"],
                            "--time-scale solves the batch in one piece")):
        assert cli.main(_args(src, tmp_path / "bad", *extra)) == 2
        assert message in capsys.readouterr().err
    assert cli.main(["generate", "--input", str(src), "--time-scale", "--out",
                     str(tmp_path / "bad")]) == 2
    assert "--time-scale slows paths until they keep their limits" in capsys.readouterr().err
    dup = tmp_path / "dup.csv"  # timed by --speed: the repeated waypoint takes no time
    dup.write_text("path_id,x\na,0\na,1\na,1\na,2\n")
    assert cli.main(["generate", "--input", str(dup), "--speed", "1", "--vmax", "1",
                     "--time-scale", "--out", str(tmp_path / "bad")]) == 2
    assert "path 'a' has waypoints 1 and 2 at t = 1 and 1" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


@pytest.mark.long
def test_time_scale_with_end_rest_and_hold(tmp_path, capsys):
    """--end rest (the default) after the retimed end: each path is at rest from its retimed
    end, so its exports stop there (settle_time 0 to the tolerance's sample)."""
    src = tmp_path / "fast.csv"
    src.write_text(CSV)
    args = [a for a in _args(src, tmp_path / "rest", "--time-scale", "3", "--hold", "0.5")
            if a not in ("--end", "moving")]
    assert cli.main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    got = np.load(tmp_path / "rest" / "trajectories.npz")
    assert got["settled"].all()
    for b, pid in enumerate(["fast", "easy"]):
        tp = summary["time_scale"]["waypoint_times"][pid]
        own = int(np.ceil(tp[-1] / DT - 1e-9)) + 1
        assert int(got["path_length"][b]) == own and int(got["length"][b]) >= own
