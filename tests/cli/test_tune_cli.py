"""``lqtjax tune --config``: a tiny end-to-end run, the config formats and their errors."""

import csv
import json
import os
import sys

import numpy as np
import pytest

from lqtjax import cli
from lqtjax.cli import tune as command

TINY = """\
[plant]
kind = "linear"
dof = 2
method = "discrete"
[limits]
u_max = 8.0
[references]
batch = 3
n_steps = 80
lead = 20
held_out = 1
extent = 0.1
[tune]
steps = 3
trainable = ["log_q"]
"""


def test_tune_end_to_end(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "tune.toml"
    cfg.write_text(TINY)
    out = tmp_path / "out"
    monkeypatch.setitem(sys.modules, "tqdm", None)  # no tqdm: plain progress lines
    assert cli.main(["tune", "--config", str(cfg), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    printed = json.loads(captured.out)  # stdout is the JSON summary alone ...
    assert captured.err.count("step ") == 1 and "loss" in captured.err  # ... progress on stderr
    assert sorted(os.listdir(out)) == ["history.csv", "history.json", "loss.png", "weights.json"]
    summary = json.loads((out / "weights.json").read_text())
    assert {k: v for k, v in printed.items() if k != "outputs"} == summary
    assert summary["references"] == {"train": 2, "held_out": 1, "samples": 81, "axes": 2}
    assert summary["mode"] == "forward" and summary["steps_run"] == 3
    assert summary["limits"] == {"u_max": {"value": 8.0, "from": "config"}}  # the limits applied
    assert summary["warnings"] == []
    hist = json.loads((out / "history.json").read_text())
    with open(out / "history.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [0, 1, 2]
    np.testing.assert_allclose([float(r["total"]) for r in rows], hist["total"], rtol=1e-15)
    # the weights written are the best step's: P frozen at the paper's 1, Q moved off 1e4
    best = summary["best_step"]
    assert summary["best_loss"] == pytest.approx(hist["total"][best], rel=1e-12)
    assert summary["weights"]["P"] == [1.0, 1.0]
    assert best == 0 or summary["weights"]["Q"] != summary["initial"]["Q"]
    held = summary["held_out_loss"]
    assert set(held) == {"initial", "tuned"} and held["initial"]["total"] > 0
    assert (out / "loss.png").read_bytes()[:4] == b"\x89PNG"
    assert oct((out / "weights.json").stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


_URDF = """<robot name="arm1">
  <link name="base"/>
  <link name="bar">
    <inertial><origin xyz="0.25 0 0"/><mass value="1"/>
      <inertia ixx="0.001" iyy="0.02" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><geometry><box size="0.5 0.04 0.04"/></geometry></collision>
  </link>
  <joint name="hinge" type="continuous"><parent link="base"/><child link="bar"/>
    <axis xyz="0 0 1"/><limit effort="7.5" velocity="3"/></joint>
</robot>
"""


def test_json_config_and_relative_model_path(tmp_path):
    """JSON reads as TOML does; a URDF/MJCF path is relative to the config file; the torque
    limits default to the model's (the URDF effort)."""
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "arm.urdf").write_text(_URDF)
    cfg_path = tmp_path / "t.json"
    cfg_path.write_text(json.dumps({"plant": {"kind": "computed_torque",
                                              "model": "models/arm.urdf", "site": ""}}))
    cfg = command.read_config(cfg_path)
    prob, plant = command.build_problem(cfg, cfg_path)
    assert plant["model"] == str(tmp_path / "models" / "arm.urdf")
    assert plant["kind"] == "computed_torque" and not plant["constrained"]
    assert prob.init().log_q.shape == (1,)
    cfg["plant"]["site"] = "ee"
    with pytest.raises(ValueError, match="no site named 'ee'"):
        command.build_problem(cfg, cfg_path)


@pytest.mark.parametrize("text, match", [
    ("[plants]\nkind = 'linear'\n", r"unknown table \[plants\]"),
    ("[plant]\nknd = 'linear'\n", r"unknown key\(s\) \['knd'\] in \[plant\]"),
    ("[plant]\nkind = 'quadrotor'\n", r"\[plant\] kind must be one of"),
    ("[plant]\nkind = 'linear'\ndof = 'two'\n", r"\[plant\] dof must be a int, got 'two'"),
    ("[plant]\nkind = 'computed_torque'\nmodel = 'nope.xml'\n", "neither a built-in"),
    ("[plant\n", "not valid TOML"),
])
def test_config_errors_name_the_key(tmp_path, text, match):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    with pytest.raises(ValueError, match=match):
        command.build_problem(command.read_config(cfg), cfg)


def test_reference_file_shape_is_checked(tmp_path, capsys):
    np.savez(tmp_path / "refs.npz", reference=np.zeros((2, 11, 3)))
    cfg = tmp_path / "t.toml"
    cfg.write_text('[plant]\nkind = "linear"\n[references]\nfile = "refs.npz"\n')
    assert cli.main(["tune", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "refs.npz: 'reference' must have shape (B, N+1, 2)" in err and "(2, 11, 3)" in err
    assert not (tmp_path / "o").exists()


_MJCF = """<mujoco>
  {compiler}
  <worldbody>
    <body name="bar">
      <joint name="hinge" type="hinge" axis="0 0 1" range="-3 3" limited="true"/>
      <geom type="capsule" fromto="0 0 0 0.5 0 0" size="0.02" mass="1"/>
      <site name="ee" pos="0.5 0 0"/>
    </body>
  </worldbody>
  <actuator><motor joint="hinge" gear="1" ctrlrange="-5 5" ctrllimited="true"/></actuator>
</mujoco>
"""


class _Stop(Exception):
    pass


@pytest.mark.parametrize("compiler", ["", '<compiler angle="radian"/>'])
def test_mjcf_ranges_in_degrees_are_warned_of(tmp_path, capsys, monkeypatch, compiler):
    """An MJCF without <compiler angle="radian"/>: MuJoCo reads range="-3 3" in degrees, and
    joint references at 0.5 rad leave it by far: warned of (stderr, the summary's warnings),
    with the limits applied and where they came from; in radians, no warning."""
    (tmp_path / "arm.xml").write_text(_MJCF.format(compiler=compiler))
    cfg_path = tmp_path / "tune.toml"
    cfg_path.write_text('[plant]\nkind = "computed_torque"\nmodel = "arm.xml"\nspace = "joint"\n'
                        "[references]\nbatch = 2\nn_steps = 60\nlead = 10\nextent = 0.1\n")
    cfg = command.read_config(cfg_path)
    _, plant = command.build_problem(cfg, cfg_path)
    assert plant["limits"] == {"tau_max": {"value": [5.0], "from": "model"}}  # the ctrlrange
    refs = command.load_references(cfg, cfg_path, "computed_torque", 1, plant["dt"])
    got = command.angle_warnings(cfg, cfg_path, plant, refs)
    if compiler:
        assert got == []
        return
    assert len(got) == 1 and "<compiler angle=\"radian\"/>" in got[0] and "'hinge'" in got[0]
    assert "[-3, 3] deg" in got[0]

    def stop(*args, **kwargs):  # the warning comes before the (long) MJX tuning
        raise _Stop
    monkeypatch.setattr(command, "_tune", stop)
    with pytest.raises(_Stop):
        command.run_tune(cfg_path, str(tmp_path / "out"))
    assert "lqtjax tune: warning: the MJCF has no <compiler" in capsys.readouterr().err


def test_references_outside_a_radian_joint_range_are_warned_of(tmp_path):
    """In radians (no degree hint), joint references that leave a joint's range at all are
    warned of, naming the joint and the excess; inside the range, nothing."""
    (tmp_path / "arm.xml").write_text(_MJCF.format(compiler='<compiler angle="radian"/>'))
    cfg_path = tmp_path / "tune.toml"
    cfg_path.write_text('[plant]\nkind = "computed_torque"\nmodel = "arm.xml"\nspace = "joint"\n'
                        "[references]\nbatch = 2\nn_steps = 60\nlead = 10\nextent = 0.1\n")
    cfg = command.read_config(cfg_path)
    _, plant = command.build_problem(cfg, cfg_path)
    refs = command.load_references(cfg, cfg_path, "computed_torque", 1, plant["dt"])
    assert command.angle_warnings(cfg, cfg_path, plant, refs) == []
    far = np.asarray(refs).copy()
    far[1, 5, 0] = 3.5  # the hinge's range is [-3, 3] rad
    (got,) = command.angle_warnings(cfg, cfg_path, plant, far)
    assert "[plant] model" in got and "'hinge'" in got and "leave it by up to 0.5" in got
