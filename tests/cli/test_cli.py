"""The ``lqtjax`` command line: generate on the built-in batch and on a file, and bad input."""

import argparse
import hashlib
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax import cli
from lqtjax.cli import assemble, generate, inputs, memory
from lqtjax.files import atomic as lqt_io
from lqtjax.files import formats
from lqtjax.files.atomic import save_json, save_npz

ROOT = Path(__file__).resolve().parents[2]
OLD = b"old contents"


def test_builtin_batch_is_the_paper_setting():
    ref = np.asarray(inputs.builtin_references(dt=2e-3))
    assert ref.shape[0] == 16 and ref.shape[-1] == 2
    speed = np.linalg.norm(np.diff(ref, axis=1), axis=-1) / 2e-3
    moving = speed > 0.5
    np.testing.assert_allclose(speed[moving], 1.0, rtol=2e-3)  # unit path speed (chords on arcs)


def test_generate_builtin_writes_solution(tmp_path, capsys):
    assert cli.main(["generate", "--out", str(tmp_path), "--dt", "2e-3", "--x64"]) == 0
    summary = json.loads(capsys.readouterr().out)
    data = np.load(tmp_path / "trajectories.npz")
    assert (tmp_path / "preview.png").stat().st_size > 1000
    ref = data["reference"]
    system = lqt.systems.double_integrator(2)
    direct = lqt.solve(system, lqt.Weights(1e4, 1.0), ref, 2e-3, lqt.rest_state(system, ref[:, 0]))
    np.testing.assert_allclose(data["u"], direct.u, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(data["q"], [1e4, 1e4])  # per output
    assert float(data["dt"]) == 2e-3
    # the closed loop rounds the corners: the path error is small but not zero
    assert 0.0 < summary["max_path_error"] < 0.1
    assert summary["references"] == 16


def test_generate_from_file(tmp_path):
    ref = np.stack([np.linspace(0, 1, 201), np.zeros(201)], -1)[None].repeat(3, 0)
    np.savez(tmp_path / "in.npz", reference=ref, dt=5e-3)
    out = tmp_path / "out"
    assert cli.main(["generate", "--input", str(tmp_path / "in.npz"), "--out", str(out),
                     "--method", "discrete", "--q", "100"]) == 0
    data = np.load(out / "trajectories.npz")
    # --end rest (the default) solves past the 201 samples, holding the last one for the
    # settle window: the input is the first 201 samples of the solved reference
    samples = len(data["t"])
    assert samples > 201 and data["x"].shape == (3, samples, 4)
    assert str(data["method"]) == "discrete"
    np.testing.assert_array_equal(data["reference"][:, :201], ref)
    np.testing.assert_array_equal(data["reference"][:, 201:], ref[:, -1:].repeat(samples - 201, 1))
    sol = lqt.solve(lqt.systems.double_integrator(2), lqt.Weights(100.0, 1.0),
                    jnp.asarray(data["reference"]), 5e-3,
                    lqt.rest_state(lqt.systems.double_integrator(2), ref[:, 0]), method="discrete")
    np.testing.assert_allclose(data["y"], sol.y, rtol=1e-6, atol=1e-6)




def _line(n=201, p=2, batch=(3,)):
    """Unit-speed-ish straight lines: ``batch + (n, p)``."""
    ramp = np.linspace(0.0, 1.0, n)[:, None] * np.linspace(1.0, 0.5, p)
    return np.broadcast_to(ramp, (*batch, n, p)).copy()


@pytest.fixture
def old_out(tmp_path):
    """An --out folder holding the outputs of an earlier run (which a failure must keep)."""
    out = tmp_path / "out"
    out.mkdir()
    for name in generate.OUTPUTS:
        (out / name).write_bytes(OLD)
    return out


def assert_untouched(out):
    assert sorted(os.listdir(out)) == sorted(generate.OUTPUTS)  # no new files, no .tmp left over
    for name in generate.OUTPUTS:
        assert (out / name).read_bytes() == OLD


def _write_bad(path, kind):
    if kind == "empty file":
        path.write_bytes(b"")
    elif kind == "truncated npz":
        np.savez(path, reference=_line(), dt=5e-3)
        path.write_bytes(path.read_bytes()[:300])
    elif kind == "npy file":
        with open(path, "wb") as f:
            np.save(f, _line())
    elif kind == "text file":
        path.write_text("t,x,y\n0,0,0\n")
    else:
        content = {
            "no reference": dict(ref=np.zeros((10, 2)), dt=1e-3),
            "one sample": dict(reference=np.zeros((1, 2)), dt=1e-3),
            "1-D reference": dict(reference=np.zeros(200), dt=1e-3),
            "transposed": dict(reference=np.zeros((2, 2001)), dt=1e-3),
            "too many axes": dict(reference=np.zeros((3, 200, 100)), dt=1e-3),
            "empty batch": dict(reference=np.zeros((0, 201, 2)), dt=1e-3),
            "NaN": dict(reference=np.full((201, 2), np.nan), dt=1e-3),
            "complex": dict(reference=np.zeros((201, 2), complex), dt=1e-3),
            "dt array": dict(reference=_line(), dt=np.array([1e-3, 2e-3])),
            "dt negative": dict(reference=_line(), dt=-1e-3),
            "x0 shape": dict(reference=_line(), dt=1e-3, x0=np.zeros(3)),
            "pickled": dict(reference=np.array([None, 1], dtype=object), dt=1e-3),
        }[kind]
        with open(path, "wb") as f:  # keep the name exactly (np.savez(str) appends .npz)
            np.savez(f, **content)


BAD = ["empty file", "truncated npz", "npy file", "text file", "no reference", "one sample",
       "1-D reference", "transposed", "too many axes", "empty batch", "NaN", "complex",
       "dt array", "dt negative", "x0 shape", "pickled", "missing file"]


@pytest.fixture
def no_solve(monkeypatch):
    """Bad input must be refused before lqt.solve (a transposed reference used to hang in it)."""
    def solve(*args, **kwargs):
        raise AssertionError("lqt.solve reached: the input was not checked first")
    monkeypatch.setattr(lqt, "solve", solve)


@pytest.mark.parametrize("kind", BAD)
def test_bad_input_fails_cleanly(tmp_path, old_out, capsys, no_solve, kind):
    path = tmp_path / ("in.npy" if kind == "npy file" else "in.npz")
    if kind != "missing file":
        _write_bad(path, kind)
    handler = signal.getsignal(signal.SIGTERM)
    assert cli.main(["generate", "--input", str(path), "--out", str(old_out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"lqtjax generate: error: --input {path}: ")
    assert err.count("\n") == 1 and "Traceback" not in err
    assert_untouched(old_out)
    assert signal.getsignal(signal.SIGTERM) == handler  # main restores the SIGTERM handler


def test_bad_input_creates_no_folder(tmp_path, capsys, no_solve):
    _write_bad(tmp_path / "in.npz", "transposed")
    out = tmp_path / "new" / "out"
    assert cli.main(["generate", "--input", str(tmp_path / "in.npz"), "--out", str(out)]) == 2
    assert "swapaxes" in capsys.readouterr().err  # says how to fix a transposed reference
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("out", ["file", "file/sub"])
def test_out_naming_a_file(tmp_path, capsys, no_solve, out):
    np.savez(tmp_path / "in.npz", reference=_line(), dt=5e-3)
    (tmp_path / "file").write_bytes(OLD)
    assert cli.main(["generate", "--input", str(tmp_path / "in.npz"),
                     "--out", str(tmp_path / out)]) == 2
    assert capsys.readouterr().err.startswith(f"lqtjax generate: error: --out {tmp_path / out}: ")
    assert (tmp_path / "file").read_bytes() == OLD


@pytest.mark.parametrize("option", [["--q", "nan"], ["--p", "0"], ["--s", "-1"], ["--dt", "0"]])
def test_bad_options(tmp_path, old_out, capsys, no_solve, option):
    np.savez(tmp_path / "in.npz", reference=_line(), dt=5e-3)
    assert cli.main(["generate", "--input", str(tmp_path / "in.npz"), "--out", str(old_out),
                     *option]) == 2
    assert capsys.readouterr().err.startswith(f"lqtjax generate: error: {option[0]} ")
    assert_untouched(old_out)


def test_memory_budget_refuses_before_solving(tmp_path, old_out, capsys, no_solve):
    np.savez(tmp_path / "in.npz", reference=_line(), dt=5e-3)
    assert cli.main(["generate", "--input", str(tmp_path / "in.npz"), "--out", str(old_out),
                     "--max-memory", "64K"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"lqtjax generate: error: --input {tmp_path / 'in.npz'}: ")
    assert "--max-memory" in err and "does not fit" in err
    assert_untouched(old_out)


def test_memory_estimate():
    # the reported case: N = 5e6 on the planar double integrator went past 10 GB
    assert memory.solve_memory_bytes(1, 5_000_001, 4, 2, 2, 4) > 10 * 2**30
    assert memory.solve_memory_bytes(1, 5_000_001, 4, 2, 2, 4) > memory.default_memory_budget() or (
        memory.default_memory_budget() > 32 * 2**30)
    small = memory.solve_memory_bytes(16, 2001, 4, 2, 2, 4)
    assert small < 100 * 2**20  # the built-in batch is nowhere near any budget
    assert memory.solve_memory_bytes(16, 2001, 4, 2, 2, 8) == pytest.approx(2 * small, rel=0.2)
    assert 0 < memory.default_memory_budget() < math.inf


def test_parse_size():
    assert memory.parse_size("4G") == 4 * 2**30 == memory.parse_size("4GiB")
    assert memory.parse_size("512m") == 512 * 2**20 and memory.parse_size("1e9") == 1e9
    assert memory.parse_size("none") == math.inf
    for bad in ("lots", "-1G", "0"):
        with pytest.raises(argparse.ArgumentTypeError):
            memory.parse_size(bad)


def test_late_failure_keeps_old_outputs(tmp_path, old_out, capsys, monkeypatch):
    """A failure while writing the preview leaves neither a new npz nor a temporary."""
    def plot_preview(*args, **kwargs):
        raise ValueError("preview failed")
    monkeypatch.setattr(assemble, "plot_preview", plot_preview)
    np.savez(tmp_path / "in.npz", reference=_line(), dt=5e-3)
    assert cli.main(["generate", "--input", str(tmp_path / "in.npz"), "--out", str(old_out)]) == 2
    assert "preview failed" in capsys.readouterr().err
    assert_untouched(old_out)


@pytest.mark.parametrize("shape", [(2, 201, 3), (201, 1), (3, 1, 201, 2)])
def test_any_number_of_axes(tmp_path, capsys, shape):
    """p != 2 (and an unbatched reference) runs end to end, with a preview per axis over time."""
    *batch, n, p = shape
    np.savez(tmp_path / "in.npz", reference=_line(n, p, tuple(batch)), dt=5e-3)
    out = tmp_path / "out"
    old = os.umask(0o022)
    try:
        assert cli.main(["generate", "--input", str(tmp_path / "in.npz"), "--out", str(out)]) == 0
    finally:
        os.umask(old)
    summary = json.loads(capsys.readouterr().out)
    assert summary["axes"] == p and summary["references"] == math.prod(batch)
    assert summary["preview_shows"].startswith("position, velocity, acceleration and control")
    assert summary["max_path_error"] < 0.1
    data = np.load(out / "trajectories.npz")
    # --end rest (the default) holds the last sample for the settle window after the n given
    samples = len(data["t"])
    assert samples > n and data["y"].shape == (*batch, samples, p)
    assert data["x"].shape == (*batch, samples, 2 * p)
    np.testing.assert_array_equal(data["reference"][..., :n, :], _line(n, p, tuple(batch)))
    assert sorted(os.listdir(out)) == sorted(generate.OUTPUTS)
    assert (out / "preview.png").stat().st_size > 1000
    for name in generate.OUTPUTS:
        assert (out / name).stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("mask", [0o022, 0o027], ids=["umask022", "umask027"])
def test_atomic_files_mode_follows_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        save_json(tmp_path / "a.json", {"x": np.float32(1.5)})
        save_npz(tmp_path / "b.npz", x=np.arange(3))
    finally:
        os.umask(old)
    for name in ("a.json", "b.npz"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~mask
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": 1.5}
    assert sorted(os.listdir(tmp_path)) == ["a.json", "b.npz"]


def test_atomic_files_all_or_nothing(tmp_path):
    out = tmp_path / "new" / "out"
    with pytest.raises(KeyboardInterrupt):
        with lqt_io.AtomicFiles(out) as files:
            files.stage("a").write_bytes(b"new")
            raise KeyboardInterrupt
    assert not (tmp_path / "new").exists()  # the folders it made are gone again
    out.mkdir(parents=True)
    (out / "a").write_bytes(OLD)
    with lqt_io.AtomicFiles(out) as files:
        files.stage("a").write_bytes(b"new")
        files.stage("b").write_bytes(b"new")
        assert (out / "a").read_bytes() == OLD and not (out / "b").exists()  # not before the end
    assert sorted(os.listdir(out)) == ["a", "b"] and (out / "a").read_bytes() == b"new"


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"lqtjax {lqt.__version__}"


# Sends the signal to itself while np.savez writes trajectories.npz, or after the first of the
# renames that publish the outputs: deterministic.
_SIGNAL_MID_WRITE = """
import os, signal, sys
import numpy as np
from lqtjax import cli
from lqtjax.files import formats
sig, where = getattr(signal, sys.argv[1]), sys.argv[2]
savez, replace = np.savez, os.replace
def interrupted_savez(file, /, *args, **kwargs):  # positional: the arrays include "f"
    file.write(b"partial")
    os.kill(os.getpid(), sig)
    savez(file, *args, **kwargs)
def interrupted_replace(src, dst):
    replace(src, dst)
    if os.path.basename(dst) == "trajectories.npz":  # published first, preview.png to follow
        os.kill(os.getpid(), sig)
if where == "write":
    np.savez = interrupted_savez
else:
    os.replace = interrupted_replace
sys.exit(cli.main(sys.argv[3:]))
"""


@pytest.mark.parametrize("name, code, message, where", [
    ("SIGINT", 130, "lqtjax generate: interrupted", "write"),
    # each signal and each stage once by default: SIGTERM while writing in the long profile
    pytest.param("SIGTERM", 143, "lqtjax generate: terminated", "write", marks=pytest.mark.long),
    ("SIGTERM", 143, "lqtjax generate: terminated", "rename"),
])
def test_signal_during_write(tmp_path, old_out, name, code, message, where):
    np.savez(tmp_path / "in.npz", reference=_line(), dt=5e-3)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    run = subprocess.run(
        [sys.executable, "-c", _SIGNAL_MID_WRITE, name, where, "generate", "--input",
         str(tmp_path / "in.npz"), "--out", str(old_out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == code, run.stderr
    assert run.stderr.strip().splitlines()[-1] == message and "Traceback" not in run.stderr
    if where == "write":
        assert_untouched(old_out)  # the partly written temporary is gone, the old files are kept
    else:  # the signal waits until all outputs are renamed into place: all new, no temporaries
        assert sorted(os.listdir(old_out)) == sorted(generate.OUTPUTS)
        assert all((old_out / name).read_bytes() != OLD for name in generate.OUTPUTS)
        y = np.load(old_out / "trajectories.npz")["y"]  # 201 samples, then the settle window
        assert y.shape[0] == 3 and y.shape[1] > 201 and y.shape[2] == 2


# --- waypoints in, trajectories out (issue 10) -------------------------------------------------
# The example's paths end at 1.0, 0.8 and 0.7 s: at dt = 5e-3 they are 201, 161 and 141 samples
# long, and --end rest (the default) solves them over 201 samples and the settle window.

EXAMPLE_DT = "5e-3"


@pytest.fixture(scope="module")
def example_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("example") / "out"
    code = cli.main(["generate", "--input", str(formats.example_waypoints()), "--out", str(out),
                     "--dt", EXAMPLE_DT, "--q", "1e4,5e3", "--format", "npz,csv,json,ros"])
    assert code == 0
    return out, np.load(out / "trajectories.npz")


def test_example_csv_end_to_end(example_run):
    _, data = example_run
    table = formats.read_csv(formats.example_waypoints())
    t = data["t"]
    assert data["reference"].shape == (3, len(t), 2) and len(t) > 201  # and the settle window
    for b, path in enumerate(table.paths):  # straight lines between the timed waypoints
        want = np.stack([np.interp(t, path.t, path.points[:, j]) for j in range(2)], -1)
        np.testing.assert_allclose(data["reference"][b], want, atol=1e-12)
    np.testing.assert_array_equal(data["path_length"], [201, 161, 141])  # 1.0, 0.8, 0.7 s
    # the exports run on to rest (tests/cli/test_rest.py checks where)
    assert (data["length"] > data["path_length"]).all() and data["settled"].all()
    np.testing.assert_array_equal(data["mask"].sum(axis=1), data["length"])
    # the outputs against a direct solve with the per-axis weights
    system = lqt.systems.double_integrator(2)
    ref = jnp.asarray(data["reference"], jnp.float32)
    sol = lqt.solve(system, lqt.Weights(Q=jnp.array([1e4, 5e3]), P=1.0), ref, 5e-3,
                    lqt.rest_state(system, ref[:, 0]))
    for name in ("x", "u", "y", "h", "cost"):
        np.testing.assert_allclose(data[name], getattr(sol, name), rtol=1e-5, atol=1e-5)
    assert data["G"].shape == (len(t), 2, 4)
    np.testing.assert_allclose(data["f"], data["u"] - np.einsum("kmn,bkn->bkm", data["G"],
                                                                data["x"]), atol=1e-5)


def test_example_metadata(example_run):
    out, data = example_run
    meta = json.loads((out / "metadata.json").read_text())
    assert json.loads(str(data["metadata"])) == meta
    assert meta["states"] == ["x", "y", "x_dot", "y_dot"] and meta["inputs"] == ["u_x", "u_y"]
    assert meta["units"]["x_dot"] == "m/s" and meta["units"]["u_x"] == "m/s^2"
    assert meta["lqtjax_version"] == lqt.__version__ and meta["dt"] == 5e-3
    assert meta["weights"]["q"] == [1e4, 5e3] and meta["plant"] == "double"
    assert meta["path_ids"] == ["corner", "diagonal", "late_start"]
    digest = hashlib.sha256(formats.example_waypoints().read_bytes()).hexdigest()
    assert meta["input"]["sha256"] == digest


def test_example_exports(example_run):
    out, data = example_run
    for b, name in enumerate(["corner", "diagonal", "late_start"]):
        n = int(data["length"][b])
        ros = formats.read_table_csv(out / "ros" / f"{name}.csv")
        assert list(ros)[:3] == ["time_from_start", "positions.x", "positions.y"]
        np.testing.assert_allclose(ros["time_from_start"], data["t"][:n], atol=1e-15)
        # the double integrator: velocity is x[2:], acceleration is u
        for j, axis in enumerate(("x", "y")):
            np.testing.assert_allclose(ros[f"positions.{axis}"], data["y"][b, :n, j], atol=1e-6)
            np.testing.assert_allclose(ros[f"velocities.{axis}"], data["x"][b, :n, 2 + j],
                                       atol=1e-5)
            np.testing.assert_allclose(ros[f"accelerations.{axis}"], data["u"][b, :n, j],
                                       atol=1e-4)
        table = formats.read_table_csv(out / "paths" / f"{name}.csv")
        np.testing.assert_array_equal(table["f.u_y"], data["f"][b, :n, 1])
        js = json.loads((out / "paths" / f"{name}.json").read_text())
        assert js["path_id"] == name and len(js["x.x_dot"]) == n


def test_plant_file(tmp_path):
    """--plant FILE.npz (here the hydraulic servo per axis: n = 6, m = p = 2) against a direct
    solve; the acceleration is a state (q''), so the ROS export starts at zero from rest."""
    hyd = lqt.systems.hydraulic_axes(2)
    np.savez(tmp_path / "hyd.npz", A=hyd.A, B=hyd.B, D=hyd.D)
    out = tmp_path / "out"
    assert cli.main(["generate", "--input", str(formats.example_waypoints()), "--out", str(out),
                     "--dt", EXAMPLE_DT, "--plant", str(tmp_path / "hyd.npz"), "--p", "1e-2",
                     "--format", "ros"]) == 0
    data = np.load(out / "trajectories.npz")
    ref = jnp.asarray(data["reference"], jnp.float32)
    sol = lqt.solve(hyd, lqt.Weights(Q=1e4, P=1e-2), ref, 5e-3, lqt.rest_state(hyd, ref[:, 0]))
    np.testing.assert_allclose(data["y"], sol.y, rtol=1e-5, atol=1e-5)
    assert data["x"].shape == (3, len(data["t"]), 6)  # 201 samples and the settle window
    ros = formats.read_table_csv(out / "ros" / "corner.csv")
    assert ros["accelerations.x"][0] == 0.0
    n = int(data["length"][0])  # to rest
    np.testing.assert_allclose(ros["accelerations.x"], data["x"][0, :n, 4], atol=1e-4)


@pytest.mark.parametrize("text, option, message", [
    ("path_id,t,x,y\na,0,0,0\na,1,1,oops\n", [], "row 3, column 'y': expected a number"),
    ("path_id,t,x,y\na,0,0,0\na,0,1,1\n", [], "row 3, column 't': time stamps of path 'a'"),
    ("path_id,x,y\na,0,0\na,1,1\n", [], "no time stamps (no 't' column): pass --speed"),
    ("path_id,t,x,y\na,0,0,0\na,1,1,1\n", ["--speed", "1"], "and --speed was given"),
    ("path_id,t,x,y\na,0,0,0\na,1,1,1\n", ["--q", "1,2,3"], "--q must be a number or 2"),
    ("path_id,t,x,y\na,0,0,0\na,1,1,1\n", ["--plant", "quadruple"], "--plant quadruple: exp"),
    ("path_id,t,x,y\na,0,0,0\na,1,1,1\n", ["--format", "xml"], "--format must be"),
])
def test_waypoint_errors_exit_2(tmp_path, old_out, capsys, no_solve, text, option, message):
    path = tmp_path / "w.csv"
    path.write_text(text)
    assert cli.main(["generate", "--input", str(path), "--out", str(old_out), *option]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lqtjax generate: error: ") and message in err, err
    assert err.count("\n") == 1
    assert_untouched(old_out)


@pytest.mark.parametrize("kind", ["json", "npz"])
def test_example_as_json_and_npz(tmp_path, example_run, kind):
    """The same waypoints as JSON rows or NPZ arrays give the same trajectories as the CSV."""
    _, want = example_run
    table = formats.read_csv(formats.example_waypoints())
    rows = [(pid, t, *pt) for pid, path in zip(table.path_ids, table.paths, strict=True)
            for t, pt in zip(path.t, path.points, strict=True)]
    path = tmp_path / f"w.{kind}"
    if kind == "json":
        path.write_text(json.dumps([dict(path_id=r[0], t=r[1], x=r[2], y=r[3]) for r in rows]))
    else:
        np.savez(path, path_id=[r[0] for r in rows], t=[r[1] for r in rows],
                 points=[r[2:] for r in rows], axes=["x", "y"])
    out = tmp_path / "out"
    assert cli.main(["generate", "--input", str(path), "--out", str(out), "--dt", EXAMPLE_DT,
                     "--q", "1e4,5e3"]) == 0
    got = np.load(out / "trajectories.npz")
    for name in ("reference", "mask", "length", "u", "f"):
        np.testing.assert_array_equal(got[name], want[name])
    assert json.loads(str(got["metadata"]))["input"]["format"] == f"{kind} waypoints"


def test_chunked_equals_whole_and_resumes(tmp_path, example_run, capsys):
    """--chunk-size: chunks under OUT/chunks equal the one-piece run; a rerun computes nothing."""
    from lqtjax import batch

    _, want = example_run
    out = tmp_path / "chunked"
    argv = ["generate", "--input", str(formats.example_waypoints()), "--out", str(out),
            "--dt", EXAMPLE_DT, "--q", "1e4,5e3", "--chunk-size", "2", "--no-progress"]
    assert cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["chunked"] and summary["complete"] and summary["chunk_size"] == 2
    got = batch.load_results(out)
    for name in ("reference", "mask", "length", "path_length", "settle_time", "x", "u", "f",
                 "h", "cost", "G", "t"):
        np.testing.assert_allclose(got[name], want[name], rtol=1e-6, atol=1e-6, err_msg=name)
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").iterdir()}
    assert cli.main(argv) == 0  # resume: everything is finished already
    capsys.readouterr()
    assert {p.name: p.stat().st_mtime_ns for p in (out / "chunks").iterdir()} == stamps
    assert json.loads((out / "metadata.json").read_text())["dt"] == float(EXAMPLE_DT)


def test_chunked_run_leaves_the_one_piece_files(tmp_path, capsys):
    """A finished chunked run also writes trajectories.npz (same keys, shapes, dtypes and
    values as the one-piece run, t in float64) and the PNGs; above --max-memory it says why
    not."""
    common = ["generate", "--input", str(formats.example_waypoints()), "--dt", EXAMPLE_DT,
              "--q", "1e4,5e3", "--no-progress"]
    whole, chunked = tmp_path / "whole", tmp_path / "chunked"
    assert cli.main([*common, "--out", str(whole)]) == 0
    capsys.readouterr()
    assert cli.main([*common, "--out", str(chunked), "--chunk-size", "2"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trajectories"] == str(chunked / "trajectories.npz")
    assert sorted(os.listdir(chunked)) == sorted([*os.listdir(whole), "chunks", "manifest.json"])
    want, got = np.load(whole / "trajectories.npz"), np.load(chunked / "trajectories.npz")
    assert sorted(got.files) == sorted(want.files)
    assert want["t"].dtype == got["t"].dtype == np.float64
    for name in want.files:
        assert got[name].dtype == want[name].dtype and got[name].shape == want[name].shape, name
        if name == "du":  # the interpolant's slopes: rounded unlike in a batch of 2 rows, not 3
            np.testing.assert_allclose(got[name], want[name], rtol=1e-5, atol=1e-4)
        else:
            np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    assert (chunked / "preview.png").stat().st_size > 1000
    # too big to join: the chunks stay, the one-piece files of the earlier run go
    assert cli.main([*common, "--out", str(chunked), "--chunk-size", "2",
                     "--max-memory", "1K"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trajectories"] is None and "load_results" in summary["not_assembled"]
    assert not (chunked / "trajectories.npz").exists() and not (chunked / "preview.png").exists()


def test_hard_limits_from_the_command_line(tmp_path, capsys):
    """--vmax/--amax: the written trajectories hold the limits (checked on x and u, as a user
    reads them); the unlimited run of the same input exceeds them."""
    from lqtjax.files import formats

    out = tmp_path / "lim"
    common = ["generate", "--input", str(formats.example_waypoints()), "--dt", "2e-2",
              "--method", "discrete", "--q", "1e4", "--no-progress"]
    assert cli.main([*common, "--out", str(tmp_path / "free")]) == 0
    free = np.load(tmp_path / "free" / "trajectories.npz")
    vmax, amax = 0.6, 2.0
    assert np.abs(free["x"][..., 2:]).max() > 1.2 * vmax or np.abs(free["u"]).max() > 1.2 * amax
    capsys.readouterr()
    # the example is timed at unit speed, faster than vmax = 0.6 allows: the limited paths lag
    # and cut corners by more than 5 % of their extent, so they are reported (exit 3), while
    # the limits themselves hold
    limited = [*common, "--vmax", str(vmax), "--amax", str(amax)]
    # (a looser --max-deviation accepts such paths: test_corner_cutting_is_not_feasible)
    assert cli.main([*limited, "--out", str(out)]) == 3
    summary = json.loads(capsys.readouterr().out)
    assert summary["not_feasible"]
    assert set(summary["not_feasible"].values()) == {"deviation above the bound"}
    assert summary["max_violation"] <= 1e-3
    got = np.load(out / "trajectories.npz")
    assert (~got["feasible"]).sum() == len(summary["not_feasible"])
    tol = 1e-3
    assert np.abs(got["x"][..., 2:]).max() <= vmax * (1 + tol)  # states (q, q'): q' per axis
    assert np.abs(got["u"]).max() <= amax * (1 + tol)
    # the feedforward reproduces the constrained control through the unconstrained gain
    G = got["G"]
    np.testing.assert_allclose(got["f"] + np.einsum("kmn,bkn->bkm", G, got["x"]), got["u"],
                               atol=1e-5)


def test_chunked_run_with_limits_reports_paths_not_feasible(tmp_path, capsys):
    """A chunked run with limits says which paths are not feasible and exits 3, as a one-piece
    run does (test_hard_limits_from_the_command_line)."""
    from lqtjax.files import formats

    args = ["generate", "--input", str(formats.example_waypoints()), "--dt", "2e-2", "--q",
            "1e4", "--no-progress", "--vmax", "0.6", "--amax", "2", "--chunk-size", "2",
            "--out", str(tmp_path / "c")]
    assert cli.main(args) == 3
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["chunked"] and summary["complete"]
    assert summary["not_feasible"] and set(summary["not_feasible"].values()) == {
        "deviation above the bound"}
    assert summary["max_violation"] <= 1e-3
    assert "paths not feasible" in captured.err


def _polyline_distance(y, w):
    """max over the points y (K, p) of the distance to the polyline through w (W, p)."""
    a, d = w[:-1], np.diff(w, axis=0)
    dd = np.maximum((d * d).sum(-1), 1e-300)
    t = np.clip(((y[:, None] - a) * d).sum(-1) / dd, 0, 1)
    return np.sqrt(((y[:, None] - a - t[..., None] * d) ** 2).sum(-1)).min(1).max()


def test_corner_cutting_is_not_feasible(tmp_path, capsys):
    """Waypoints timed 4x faster than the limits allow: the limited path cuts the corner; it
    is reported not feasible (deviation), named on stderr, exit 3; the deviation written equals
    the distance of the written samples to the waypoints' polyline."""
    src = tmp_path / "fast.csv"
    src.write_text("path_id,t,x,y\nslow,0,0,0\nslow,2,1,0\nslow,4,1,1\n"
                   "fast,0,0,0\nfast,0.5,1,0\nfast,1,1,1\n")
    out = tmp_path / "out"
    code = cli.main(["generate", "--input", str(src), "--dt", "2e-2", "--method", "discrete",
                     "--q", "1e4", "--no-progress", "--vmax", "1", "--amax", "3",
                     "--hold", "2", "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 3
    assert "1 of 2 paths not feasible (deviation above the bound): fast" in cap.err
    summary = json.loads(cap.out)
    assert summary["not_feasible"] == {"fast": "deviation above the bound"}
    got = np.load(out / "trajectories.npz")
    w = {"slow": np.array([[0, 0], [1, 0], [1, 1.0]]), "fast": np.array([[0, 0], [1, 0], [1, 1.0]])}
    for i, pid in enumerate(["slow", "fast"]):
        dev = _polyline_distance(got["y"][i], w[pid])
        np.testing.assert_allclose(summary["deviation"][pid], dev, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(got["deviation"][i], dev, rtol=1e-4, atol=1e-6)
    assert summary["deviation"]["fast"] > 0.05 > summary["deviation"]["slow"]
    assert got["feasible"].tolist() == [True, False]
    # a looser bound accepts it; a bad bound is refused before anything is written
    capsys.readouterr()
    assert cli.main(["generate", "--input", str(src), "--dt", "2e-2", "--method", "discrete",
                     "--no-progress", "--vmax", "1", "--amax", "3", "--hold", "2",
                     "--max-deviation", "1", "--out", str(tmp_path / "loose")]) == 0
    assert cli.main(["generate", "--input", str(src), "--max-deviation", "-1",
                     "--vmax", "1", "--method", "discrete", "--out", str(tmp_path / "bad")]) == 2
    assert "--max-deviation must be a positive number" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


SUSPICIOUS = """path_id,t,x,y
a,0,0,0
a,0.5,1,0
b,0,1,1
a,1.0,0.5,0.5
c,0,0,0
c,0.3,0.2,0
c,1.0,0.4,0
"""


def test_suspicious_waypoints_warn(tmp_path, capsys):
    """A single-waypoint path, interleaved rows and --dt longer than a waypoint interval are
    legal but suspicious: each gets a warning on stderr, in the summary and in metadata.json."""
    path, out = tmp_path / "w.csv", tmp_path / "out"
    path.write_text(SUSPICIOUS)
    assert cli.main(["generate", "--input", str(path), "--out", str(out), "--dt", "0.4",
                     "--no-progress"]) == 0
    captured = capsys.readouterr()
    warned = [line for line in captured.err.splitlines() if "warning:" in line]
    assert len(warned) == 3, captured.err
    assert "path 'b' has a single waypoint (row 4)" in warned[0]
    assert "rows of path 'a' are interleaved with other paths (row 5 follows path 'b')" in warned[1]
    assert "--dt 0.4 is longer than the shortest interval between waypoints (0.3 s, path 'c')" \
        in warned[2]
    summary = json.loads(captured.out)
    assert summary["warnings"] == [w.split("warning: ", 1)[1] for w in warned]
    meta = json.loads((out / "metadata.json").read_text())
    assert json.dumps(meta).count("single waypoint") == 1


def test_ordinary_waypoints_do_not_warn(example_run):
    out, _ = example_run
    assert json.loads((out / "metadata.json").read_text())["input"]["warnings"] == []


def test_rerun_with_fewer_paths_leaves_exactly_the_last_run(tmp_path, capsys):
    """A rerun into the same --out with fewer paths and fewer formats removes the earlier run's
    per-path files and the folder of a format not asked for; a user's own file stays."""
    three = tmp_path / "three.csv"
    three.write_text(formats.example_waypoints().read_text())
    out = tmp_path / "out"
    assert cli.main(["generate", "--input", str(three), "--out", str(out), "--dt", EXAMPLE_DT,
                     "--format", "csv,ros", "--no-progress"]) == 0
    assert len(os.listdir(out / "paths")) == 3 and len(os.listdir(out / "ros")) == 3
    (out / "notes.txt").write_text("mine")
    lines = three.read_text().splitlines()
    first = [lines[0]] + [r for r in lines[1:] if r.split(",")[0] == lines[1].split(",")[0]]
    one = tmp_path / "one.csv"
    one.write_text("\n".join(first) + "\n")
    capsys.readouterr()
    assert cli.main(["generate", "--input", str(one), "--out", str(out), "--dt", EXAMPLE_DT,
                     "--format", "csv", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    pid = lines[1].split(",")[0]
    assert sorted(os.listdir(out / "paths")) == [f"{pid}.csv"]
    assert not (out / "ros").exists()
    assert (out / "notes.txt").read_text() == "mine"
    assert len(summary["removed_from_earlier_run"]) == 5
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["path_ids"] == [pid]
