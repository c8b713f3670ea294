"""``lqtjax generate --model``: joints as axes, range warnings, a URDF's velocity limits as the
default ``--vmax`` (lqtjax/cli/model.py)."""

import json

import numpy as np
import pytest

from lqtjax import cli
from lqtjax.cli import model as jm

URDF = """<?xml version="1.0"?>
<robot name="arm2">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tool"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1.0" upper="1.0" effort="50" velocity="{v1}"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="l1"/><child link="l2"/><axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="0.5" effort="20" velocity="{v2}"/>
  </joint>
  <joint name="flange" type="fixed"><parent link="l2"/><child link="tool"/></joint>
</robot>
"""


def _urdf(tmp_path, v1="0.8", v2="1.2"):
    path = tmp_path / "arm2.urdf"
    path.write_text(URDF.format(v1=v1, v2=v2))
    return path


def _waypoints(tmp_path, names=("shoulder", "elbow"), elbow_end=-0.4):
    rows = [f"path_id,t,{names[0]},{names[1]}",
            "a,0,0,0", "a,1.5,0.5,-0.3", f"a,3,0.2,{elbow_end}",
            "b,0,0.1,0", "b,2,-0.4,0.2"]
    path = tmp_path / "wp.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def test_read_urdf_movable_joints_in_file_order(tmp_path):
    joints = jm.read_urdf(_urdf(tmp_path))
    assert [j["name"] for j in joints] == ["shoulder", "elbow"]  # the fixed flange is left out
    assert joints[1]["lower"] == -2.0 and joints[1]["upper"] == 0.5
    assert joints[0]["velocity"] == 0.8


def test_axes_map_by_name_then_by_order(tmp_path):
    path = _urdf(tmp_path)
    ref = np.zeros((1, 3, 2))
    by_name = jm.load(str(path), ["elbow", "shoulder"], ref)
    assert by_name.joints == ["elbow", "shoulder"]
    np.testing.assert_array_equal(by_name.velocity, [1.2, 0.8])
    assert jm.load(str(path), ["q0", "q1"], ref).joints == ["shoulder", "elbow"]
    with pytest.raises(ValueError, match=r"2 movable joints \['shoulder', 'elbow'\].*3 axes"):
        jm.load(str(path), ["a", "b", "c"], np.zeros((1, 3, 3)))


def test_range_warning_names_joint_path_and_excess(tmp_path):
    model = jm.load(str(_urdf(tmp_path)), ["shoulder", "elbow"], np.zeros((1, 3, 2)))
    ref = np.zeros((2, 4, 2))
    ref[1, 2, 1] = 0.75  # elbow's upper end is 0.5
    mask = np.ones((2, 4), bool)
    (w,) = jm.range_warnings(model, ref, mask, ["p0", "p1"])
    assert "'elbow'" in w and "[-2, 0.5]" in w and "0.25" in w and "paths p1" in w
    mask[1, 2] = False  # a sample after the path's end does not count
    assert jm.range_warnings(model, ref, mask, ["p0", "p1"]) == []


def test_bad_urdf_is_a_value_error(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><joint name='j' type='revolute'><limit velocity='fast'/></joint>"
                   "</robot>")
    with pytest.raises(ValueError, match="limit velocity='fast' is not a number"):
        jm.read_urdf(bad)
    with pytest.raises(ValueError, match="no such file"):
        jm.load(str(tmp_path / "missing.urdf"), ["a"], np.zeros((1, 2, 1)))


def test_generate_reads_urdf_velocity_limits_as_vmax(tmp_path, capsys):
    """The URDF's velocity limits become --vmax (method discrete by default with limits), the
    written velocities keep them, and the elbow's excursion past its range is warned of."""
    out = tmp_path / "out"
    args = ["generate", "--input", str(_waypoints(tmp_path, elbow_end=0.7)), "--model",
            str(_urdf(tmp_path)), "--dt", "2e-2", "--plant", "double", "--no-progress",
            "--end", "moving", "--max-deviation", "10", "--out", str(out)]
    assert cli.main(args) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["limits_from_model"] == {"model": str(_urdf(tmp_path)), "vmax": [0.8, 1.2]}
    assert any("read from --model" in w for w in summary["warnings"])
    assert any("'elbow'" in w and "leave it by up to 0.2" in w for w in summary["warnings"])
    assert "read from --model" in captured.err
    got = np.load(out / "trajectories.npz")
    assert got["feasible"].all()
    speed = np.abs(got["x"][..., 2:])  # states (q, q'): the joint speeds
    assert np.all(speed.max(axis=(0, 1)) <= np.array([0.8, 1.2]) * (1 + 1e-3))
    assert speed[..., 0].max() > 0.5 * 0.8  # the limit is reached, not vacuous
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["method"] == "discrete"


def test_explicit_vmax_wins_and_missing_velocity_is_said(tmp_path, capsys):
    wp, urdf = _waypoints(tmp_path), _urdf(tmp_path, v2="0")
    model = jm.load(str(urdf), ["shoulder", "elbow"], np.zeros((1, 2, 2)))
    assert np.isnan(model.velocity).sum() == 0 and model.velocity[1] == 0.0

    class Args:
        model, unit, vmax = str(urdf), "rad", None

    class Inputs:
        reference, mask, path_ids, axes = (np.zeros((1, 2, 2)), np.ones((1, 2), bool), ["a"],
                                           ["shoulder", "elbow"])

    warnings, read = jm.apply(Args, Inputs)
    assert read == {} and Args.vmax is None
    assert any("no velocity limit for joint(s) ['elbow']" in w for w in warnings)
    Args.vmax = "2"
    assert jm.apply(Args, Inputs)[1] == {} and Args.vmax == "2"
    del wp


def test_builtin_model_joints_from_mujoco():
    """A built-in (MJCF) arm: MuJoCo's joints and ranges, no velocity limits."""
    from lqtjax.mjx import load as mload

    m = mload.load_model("two_link", warn=False)
    model = jm.load("two_link", ["a", "b"], np.zeros((1, 2, 2)))
    assert model.kind == "builtin" and len(model.joints) == m.njnt == 2
    assert np.isnan(model.velocity).all()
    for j in range(m.njnt):
        lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-np.inf, np.inf)
        assert (model.lower[j], model.upper[j]) == (lo, hi)
