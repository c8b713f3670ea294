"""Waypoint files in CSV, JSON and NPZ (lqtjax.files.formats): the same table from each, and errors
that name the file, the row and the column."""

import io
import json

import numpy as np
import pytest

from lqtjax.files import formats

ROWS = [("a", 0.0, 0.0, 0.0, 1.0), ("a", 1.0, 1.0, 0.5, 1.0), ("b", 0.5, 2.0, 0.0, -1.0),
        ("a", 2.0, 1.0, 1.0, 0.0), ("b", 1.5, 3.0, 1.0, -2.0)]
AXES = ["q0", "q1", "q2"]


def _write(tmp_path, kind, rows=ROWS, columns=("path_id", "t", *AXES)):
    path = tmp_path / f"w.{kind}"
    if kind == "csv":
        path.write_text(",".join(columns) + "\n"
                        + "".join(",".join(str(v) for v in r) + "\n" for r in rows))
    elif kind == "json":
        path.write_text(json.dumps([dict(zip(columns, r, strict=True)) for r in rows]))
    else:
        cols = list(zip(*rows, strict=True))
        with open(path, "wb") as f:
            np.savez(f, path_id=np.array(cols[0]), t=np.array(cols[1]),
                     points=np.array(cols[2:]).T, axes=np.array(AXES))
    return path


@pytest.mark.parametrize("kind", ["csv", "json", "npz"])
def test_each_format_reads_the_same_table(tmp_path, kind):
    path = _write(tmp_path, kind)
    read = {"csv": formats.read_csv, "json": formats.read_json,
            "npz": lambda p: formats.read_npz_waypoints(p, dict(np.load(p)))}[kind]
    table = read(path)
    assert table.path_ids == ["a", "b"] and table.axes == AXES and table.timed
    np.testing.assert_array_equal(table.paths[0].t, [0.0, 1.0, 2.0])  # rows of a path, in order
    np.testing.assert_array_equal(table.paths[0].points, [r[2:] for r in ROWS if r[0] == "a"])
    np.testing.assert_array_equal(table.paths[1].points, [r[2:] for r in ROWS if r[0] == "b"])
    assert table.paths[0].dwell is None


def test_json_object_form_and_dwell_column(tmp_path):
    rows = [dict(path_id=1, dwell=0.5, x=0.0), dict(path_id=1, dwell=0.0, x=2.0)]
    path = tmp_path / "w.json"
    path.write_text(json.dumps({"waypoints": rows}))
    table = formats.read_json(path)
    assert table.path_ids == ["1"] and table.axes == ["x"] and not table.timed
    np.testing.assert_array_equal(table.paths[0].dwell, [0.5, 0.0])
    assert table.paths[0].t is None


CSV_ERRORS = [
    ("path_id,t,q0\na,0,1\na,1,x\n", "row 3, column 'q0': expected a number, got 'x'"),
    ("path_id,t,q0\na,0,1\na,0,2\n", "row 3, column 't': time stamps of path 'a' must increase"),
    ("path_id,t,q0\na,0,1\na,1\n", "row 3: 2 values for 3 columns"),
    ("path_id,t,q0\na,-1,1\n", "row 2, column 't': time stamps must be >= 0"),
    ("path_id,t,q0\na,0,nan\n", "row 2, column 'q0': expected a finite number"),
    ("t,q0\n0,1\n", "row 1 (header): needs a 'path_id' column"),
    ("path_id,t\na,0\n", "row 1 (header): no coordinate columns"),
    ("path_id,q0,q0\na,0,1\n", "row 1 (header): column 'q0' appears more than once"),
    ("path_id,t,q0\n", "no waypoints"),
    ("", "the file is empty"),
]


@pytest.mark.parametrize("text, message", CSV_ERRORS)
def test_csv_errors_name_file_row_and_column(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError) as err:
        formats.read_csv(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_json_and_npz_errors_name_row_and_column(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps([{"path_id": "a", "t": 0, "x": 1}, {"path_id": "a", "t": 1}]))
    with pytest.raises(ValueError, match=r"bad.json: row 2: missing column 'x'"):
        formats.read_json(path)
    path.write_text(json.dumps([{"path_id": "a", "t": 0, "x": True}]))
    with pytest.raises(ValueError, match=r"bad.json: row 1, column 'x': expected a number"):
        formats.read_json(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        formats.read_json(path)
    npz = tmp_path / "bad.npz"
    data = dict(path_id=np.array(["a", "a"]), t=np.array([0.0, 1.0, 2.0]), points=np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"bad.npz: 't' must have shape \(2,\)"):
        formats.read_npz_waypoints(npz, data)
    data["t"] = np.array([1.0, 0.5])
    with pytest.raises(ValueError, match=r"bad.npz: row 1, column 't': time stamps of path 'a'"):
        formats.read_npz_waypoints(npz, data)


def test_read_system(tmp_path):
    A, B, D = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0]])
    np.savez(tmp_path / "s.npz", A=A, B=B, C=D)  # C is accepted for D
    for got, want in zip(formats.read_system(tmp_path / "s.npz"), (A, B, D), strict=True):
        np.testing.assert_array_equal(got, want)
    np.savez(tmp_path / "bad.npz", A=A, B=B.T, D=D)
    with pytest.raises(ValueError, match=r"shapes must be A \(n, n\), B \(n, m\)"):
        formats.read_system(tmp_path / "bad.npz")
    np.savez(tmp_path / "missing.npz", A=A)
    with pytest.raises(ValueError, match=r"missing \['B', 'D'\]"):
        formats.read_system(tmp_path / "missing.npz")


def test_csv_table_round_trip_and_ros_columns(tmp_path):
    t = np.linspace(0.0, 1.0, 7)
    q = np.stack([np.sin(t), np.cos(t)], -1) / 3.0  # floats without a short decimal form
    cols = formats.ros_table(t, q, 2 * q, 3 * q, ["j1", "j2"])
    assert list(cols) == ["time_from_start", "positions.j1", "positions.j2", "velocities.j1",
                          "velocities.j2", "accelerations.j1", "accelerations.j2"]
    buf = io.StringIO()
    formats.write_csv(buf, cols)
    (tmp_path / "r.csv").write_text(buf.getvalue())
    back = formats.read_table_csv(tmp_path / "r.csv")
    for name, values in cols.items():
        np.testing.assert_array_equal(back[name], values)  # exact: repr of float64


def test_example_is_packaged_and_readable():
    table = formats.read_csv(formats.example_waypoints())
    assert len(table.paths) == 3 and table.axes == ["x", "y"] and table.timed


def test_csv_values_are_shortest_and_exact_per_dtype(tmp_path):
    """Text exports print the shortest form that reads back exactly in the column's dtype."""
    rng = np.random.default_rng(3)
    x32 = rng.standard_normal(50).astype(np.float32)
    x64 = rng.standard_normal(50)
    path = tmp_path / "t.csv"
    with open(path, "w") as f:
        formats.write_csv(f, {"a": x32, "b": x64, "c": np.float32([0.005] * 50)})
    rows = path.read_text().splitlines()
    assert rows[1].split(",")[2] == "0.005"  # not 0.004999999888241291
    back = formats.read_table_csv(path)
    np.testing.assert_array_equal(back["a"].astype(np.float32), x32)
    np.testing.assert_array_equal(back["b"], x64)
    width32 = max(len(v) for r in rows[1:] for v in r.split(",")[:1])
    assert width32 <= 15  # a float32 needs at most 9 significant digits (+ sign, point, exponent)
