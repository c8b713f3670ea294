"""Plants by name and per-axis weights for ``lqtjax generate`` (lqtjax.cli.pipeline), and the
per-axis plant builders of lqtjax.plants.systems, against their definitions."""

import numpy as np
import pytest
import scipy.linalg

import lqtjax as lqt
from lqtjax import laws
from lqtjax.cli import pipeline
from lqtjax.plants import systems


def test_triple_integrator_is_q_triple_dot_equals_u():
    s = systems.triple_integrator(2)
    A, B, D = (np.asarray(a) for a in s)
    assert A.shape == (6, 6) and B.shape == (6, 2) and D.shape == (2, 6)
    np.testing.assert_array_equal(np.linalg.matrix_power(A, 3), 0)  # nilpotent chain
    np.testing.assert_array_equal(D @ B, 0)
    np.testing.assert_array_equal(D @ A @ B, 0)
    np.testing.assert_array_equal(D @ A @ A @ B, np.eye(2))  # y''' = u, axis by axis


def test_hydraulic_axes_are_the_servo_per_axis():
    s = systems.hydraulic_axes(3)
    one = systems.hydraulic_servo(50.0, 0.35, 1.0)
    # the servo per joint, block diagonal, reordered from (q, q', q'')-per-joint to blocks
    perm = np.arange(9).reshape(3, 3).T.ravel()  # block order: state j of joint i at j*3 + i
    A = scipy.linalg.block_diag(*[np.asarray(one.A)] * 3)
    B = scipy.linalg.block_diag(*[np.asarray(one.B)] * 3)
    D = scipy.linalg.block_diag(*[np.asarray(one.D)] * 3)
    np.testing.assert_array_equal(np.asarray(s.A), A[np.ix_(perm, perm)])
    np.testing.assert_array_equal(np.asarray(s.B), B[perm])
    np.testing.assert_array_equal(np.asarray(s.D), D[:, perm])


def test_default_servo_is_the_papers_study():
    j = laws.TR400_JOINT1
    assert (systems.SERVO_OMEGA_H, systems.SERVO_ZETA, systems.SERVO_K) == (
        j.omega_h, j.zeta, j.K)


def test_state_names():
    assert systems.state_names(systems.double_integrator(2), ["a", "b"]) == [
        "a", "b", "a_dot", "b_dot"]
    assert systems.state_names(systems.triple_integrator(1), ["q"]) == ["q", "q_dot", "q_ddot"]
    odd = lqt.LinearSystem(np.zeros((3, 3)), np.zeros((3, 1)), np.zeros((2, 3)))
    assert systems.state_names(odd, ["a", "b"]) == ["x0", "x1", "x2"]


@pytest.mark.parametrize("spec, n, m, unit", [("double", 6, 3, "rad/s^2"),
                                              ("triple", 9, 3, "rad/s^3"),
                                              ("hydraulic", 9, 3, "valve units")])
def test_plant_by_name(spec, n, m, unit):
    plant = pipeline.plant(spec, ["j1", "j2", "j3"], "rad")
    assert (plant.system.n_states, plant.system.n_inputs) == (n, m)
    assert len(plant.states) == n and plant.states[3:6] == ["j1_dot", "j2_dot", "j3_dot"]
    assert plant.units[plant.inputs[0]].startswith(unit)
    assert plant.units["j1_dot"] == "rad/s"


def test_plant_from_file(tmp_path):
    s = systems.double_integrator(2)
    np.savez(tmp_path / "s.npz", A=s.A, B=s.B, D=s.D)
    plant = pipeline.plant(str(tmp_path / "s.npz"), ["x", "y"])
    np.testing.assert_array_equal(plant.system.A, s.A)
    with pytest.raises(ValueError, match=r"D has 2 outputs .* p = 3 coordinates"):
        pipeline.plant(str(tmp_path / "s.npz"), ["x", "y", "z"])
    with pytest.raises(ValueError, match="no such file"):
        pipeline.plant(str(tmp_path / "missing.npz"), ["x"])
    with pytest.raises(ValueError, match=r"expected one of \('double', 'triple'"):
        pipeline.plant("quadruple", ["x"])


def test_per_axis_weights():
    np.testing.assert_array_equal(pipeline.per_axis("1e4", 3, "--q"), [1e4, 1e4, 1e4])
    np.testing.assert_array_equal(pipeline.per_axis("1e4, 1e4,5e3", 3, "--q"), [1e4, 1e4, 5e3])
    for text, match in (("1,2", "--q must be a number or 3 comma-separated numbers"),
                        ("a", "--q must be a number"), ("1,-1,1", "must be finite and >= 0"),
                        ("nan", "must be finite")):
        with pytest.raises(ValueError, match=match):
            pipeline.per_axis(text, 3, "--q")
    with pytest.raises(ValueError, match="> 0"):
        pipeline.per_axis("0", 2, "--p", positive=True)
