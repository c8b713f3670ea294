"""The ``lqtjax`` command line: generate on the built-in batch and on a file, and bad input."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax import cli


def test_builtin_batch_is_the_paper_setting():
    ref = np.asarray(cli.builtin_references(dt=2e-3))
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
    assert float(data["q"]) == 1e4 and float(data["dt"]) == 2e-3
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
    assert data["x"].shape == (3, 201, 4) and str(data["method"]) == "discrete"
    sol = lqt.solve(lqt.systems.double_integrator(2), lqt.Weights(100.0, 1.0), jnp.asarray(ref),
                    5e-3, lqt.rest_state(lqt.systems.double_integrator(2), ref[:, 0]),
                    method="discrete")
    np.testing.assert_allclose(data["y"], sol.y, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("content", [dict(ref=np.zeros((10, 2))), dict(reference=np.zeros((1, 2)))])
def test_bad_input_fails_cleanly(tmp_path, capsys, content):
    np.savez(tmp_path / "bad.npz", dt=1e-3, **content)
    out = tmp_path / "out"
    assert cli.main(["generate", "--input", str(tmp_path / "bad.npz"), "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())  # nothing partly written
