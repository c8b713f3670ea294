"""lqtjax.tuning: gradients against central finite differences, tuning judged on held-out
references against the paper's hand-set weights, and the input errors."""

import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.flatten_util import ravel_pytree

import lqtjax as lqt
from lqtjax import laws
from lqtjax import tuning as tn
from lqtjax.mjx import plants as mp

DT = 1e-3
# Adam steps of the two tuning tests: 15 reach 46 % (computed torque) and 51 % (hydraulic) lower
# held-out losses than the paper's weights (30 steps: 45 % and 56 %), against the 20 % asked
STEPS = 15


def _paths(seed, batch, n_steps, dim, *, speed, extent, center, lead=200, n_waypoints=3):
    """Random waypoint paths that start at rest: the first point held for ``lead`` steps."""
    r = lqt.references.random_waypoint_paths(
        jax.random.PRNGKey(seed), batch, n_waypoints, dim, DT, n_steps - lead, speed=speed,
        extent=extent, center=jnp.asarray(center, float))
    return jnp.concatenate([jnp.repeat(r[:, :1], lead, axis=1), r], axis=1)


def _ct_paths(seed, batch=3, n_steps=1000, **kw):
    return _paths(seed, batch, n_steps, 2, speed=1.0, extent=0.25, center=(0.0, 0.7), **kw)


def _hyd_paths(seed, batch=3, n_steps=1000, **kw):
    return _paths(seed, batch, n_steps, 3, speed=0.5, extent=0.3, center=(0.0, 0.3, 0.4), **kw)


@pytest.fixture(scope="module")
def ct():
    """Task-space 2-link arm (§5) with torque limits; 3 training, 3 held-out references, 1 s."""
    plant = mp.computed_torque_plant("two_link", space="task", dt=DT)
    return tn.computed_torque_problem(plant, tau_max=(25.0, 6.0), extend=0.3), _ct_paths(10), \
        _ct_paths(11)


@pytest.fixture(scope="module")
def hyd_plant():
    return mp.hydraulic_plant("hydraulic_arm", measurement="position", dt=DT)


@pytest.fixture(scope="module")
def hyd(hyd_plant):
    """The 3-joint hydraulic arm (§6) at 100 Hz, valve |u| <= 1 and pressure limits."""
    plant = hyd_plant
    prob = tn.hydraulic_problem(plant, pressure_max=(150.0, 400.0, 150.0), extend=0.3)
    return prob, _hyd_paths(10), _hyd_paths(11)


@pytest.fixture(scope="module")
def lin():
    """The ideal double-integrator loop (no MJX) with an acceleration limit."""
    prob = tn.linear_problem(dt=DT, u_max=8.0, extend=0.3)
    return prob, _ct_paths(10, n_steps=600), _ct_paths(11, n_steps=600)


@pytest.fixture(scope="module")
def lin_s():
    """The same loop without extension (S acts inside the window) and parameters with S: the
    tests below share its compiled loss, forward and reverse gradients (~1 min each)."""
    prob = tn.linear_problem(dt=DT, u_max=8.0)
    return prob, prob.init()._replace(log_s=jnp.log(jnp.array([50.0, 20.0])))


def _fd_errors(prob, params, refs, mode):
    """Gradient of ``mode`` vs central differences of the loss (step 1e-4 in the logs)."""
    _, grads = tn.value_and_grad(prob, params, refs, mode=mode)
    g = np.asarray(ravel_pytree(grads)[0])
    flat, unravel = ravel_pytree(params)

    def f(v):
        return tn.evaluate(prob, unravel(v), refs).total

    h = 1e-4
    fd = np.array([(f(flat + h * e) - f(flat - h * e)) / (2 * h) for e in np.eye(flat.size)])
    comp = np.max(np.abs(g - fd) / np.maximum(np.abs(fd), 1e-3 * np.max(np.abs(fd))))
    return np.linalg.norm(g - fd) / np.linalg.norm(fd), comp


# ----------------------------------------------------------------------------- gradients
@pytest.mark.slow
@pytest.mark.parametrize("mode", [
    "forward",
    # reverse mode through the MJX rollout is a second compile of ~1 min (the costliest of this
    # module); by default reverse mode of tn.value_and_grad is checked against central
    # differences on the linear problem (test_linear_gradient_matches_finite_differences_with_s)
    # and jax.grad through the 2-link task-space MJX rollout in tests/mjx/test_mjx_lqt.py
    pytest.param("reverse", marks=pytest.mark.skipif(
        not os.environ.get("LQTJAX_LONG"), reason="long profile: make test-long")),
])
def test_ct_gradient_matches_finite_differences(ct, mode):
    prob, train, _ = ct
    norm, comp = _fd_errors(prob, prob.init(), train, mode)
    print(f"computed torque, {mode}: FD error {norm:.2e} (norm), {comp:.2e} (component)")
    assert norm < 1e-4 and comp < 1e-4


@pytest.mark.slow
def test_hydraulic_gradient_matches_finite_differences(hyd):
    prob, train, _ = hyd
    norm, comp = _fd_errors(prob, prob.init(), train, "forward")
    print(f"hydraulic, forward: FD error {norm:.2e} (norm), {comp:.2e} (component)")
    assert norm < 1e-4 and comp < 1e-4


def test_linear_gradient_matches_finite_differences_with_s(lin, lin_s):
    _, train, _ = lin
    lin0, params = lin_s  # no extension: S acts inside the window
    for mode in ("forward", "reverse"):
        norm, comp = _fd_errors(lin0, params, train, mode)
        assert norm < 1e-4 and comp < 1e-4, (mode, norm, comp)


# ----------------------------------------------------------------------------- tuning
def _tune_and_compare(prob, train, held, **kw):
    res = tn.tune(prob, prob.init(), train, progress=False, **kw)
    out = tn.compare(prob, held, {"paper": prob.init(), "tuned": res})
    gain = tn.improvement(out["paper"], out["tuned"])
    print(f"held-out: paper {out['paper'].total:.4g} (limit ratio {out['paper'].limit_ratio:.3f}"
          f"), tuned {out['tuned'].total:.4g} (limit ratio {out['tuned'].limit_ratio:.3f}): "
          f"{100 * gain:.1f}% lower; {res.seconds:.1f} s, mode {res.mode}")
    return res, out, gain


@pytest.mark.slow
def test_ct_tuning_beats_paper_weights_on_held_out(ct):
    prob, train, held = ct
    res, out, gain = _tune_and_compare(prob, train, held, steps=STEPS, learning_rate=0.1)
    assert res.mode == "forward" and res.status == "completed"
    assert res.history.total.shape == (STEPS,) and res.best_loss < res.history.total[0]
    assert res.best_loss == res.history.total[res.best_step]
    assert gain >= 0.2
    assert out["tuned"].limit_ratio <= 1.0 and out["tuned"].rms < out["paper"].rms
    np.testing.assert_allclose(res.weights.Q, jnp.exp(res.params.log_q))


@pytest.mark.slow
def test_hydraulic_tuning_beats_paper_weights_on_held_out(hyd):
    prob, train, held = hyd
    res, out, gain = _tune_and_compare(prob, train, held, steps=STEPS, learning_rate=0.05)
    assert res.kp.shape == (3,) and gain >= 0.2
    assert out["tuned"].limit_ratio <= 1.0 and out["tuned"].rms < out["paper"].rms


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("LQTJAX_LONG") != "1",
                    reason="a timing run (50 s): LQTJAX_LONG=1 (make test-long)")
def test_tuning_time_8_references_2s_50_steps():
    """The acceptance case: 8 references of 2 s at 1 kHz, 50 Adam steps; prints the time."""
    start = time.perf_counter()
    plant = mp.computed_torque_plant("two_link", space="task", dt=DT)
    prob = tn.computed_torque_problem(plant, tau_max=(25.0, 6.0))
    train = _ct_paths(0, batch=8, n_steps=2000, lead=250, n_waypoints=4)
    res = tn.tune(prob, prob.init(), train, steps=50, learning_rate=0.1, progress=False)
    total = time.perf_counter() - start
    print(f"\n2-link, 8 refs x 2 s at 1 kHz, 50 steps ({res.mode} mode): {total:.1f} s in all "
          f"(tune {res.seconds:.1f} s incl. compilation); loss {res.history.total[0]:.4g} -> "
          f"{res.best_loss:.4g}")
    assert res.history.total.shape == (50,) and res.best_loss < res.history.total[0]


def test_linear_tuning_options(lin, lin_s, capsys, monkeypatch):
    _, train, held = lin
    prob, p0 = lin_s  # its evaluate and reverse gradient are compiled once for the module
    mask = tn.TuningParams(log_q=True, log_p=False, log_s=False, log_kp=None)
    kw = {"steps": 12, "learning_rate": 0.2, "trainable": mask, "batch_size": 2, "seed": 3}
    a = tn.tune(prob, p0, train, progress=False, **kw)
    b = tn.tune(prob, p0, train, progress=False, **kw)
    for x, y in zip(a.history, b.history, strict=True):  # seeded minibatches: reproducible
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.params.log_p, p0.log_p)  # frozen
    np.testing.assert_array_equal(a.params.log_s, p0.log_s)
    assert a.mode == "forward" and a.best_loss < a.history.total[0]
    c = tn.tune(prob, p0, train, progress=False, **{**kw, "seed": 4})
    assert not np.array_equal(a.history.total, c.history.total)
    # any optax transformation, reverse mode, early stopping, printed progress without tqdm
    monkeypatch.setitem(sys.modules, "tqdm", None)
    d = tn.tune(prob, p0, train, steps=200, optimizer=optax.sgd(1e-9), mode="reverse",
                patience=3, min_delta=1e-3, progress=True, print_every=1)
    assert d.status == "early_stopped" and len(d.history.total) == 4 and d.mode == "reverse"
    assert capsys.readouterr().out.count("step") == 4
    assert tn.evaluate(prob, a, held).total < tn.evaluate(prob, p0, held).total


def test_float32_stays_float32_and_finite():
    """A float32 model under the global x64 flag: float32 parameters, finite loss and steps
    (the power means stay finite when every excess underflows to 0)."""
    system = lqt.systems.double_integrator(2, dtype=jnp.float32)
    prob = tn.linear_problem(system, dt=DT, u_max=8.0, extend=0.3)
    refs = _ct_paths(10, n_steps=600).astype(jnp.float32)
    assert prob.init().log_q.dtype == jnp.float32
    terms, grads = tn.value_and_grad(prob, prob.init(), refs)
    assert terms.total.dtype == grads.log_q.dtype == jnp.float32
    assert np.all(np.isfinite(ravel_pytree(grads)[0])) and terms.penalty >= 0
    res = tn.tune(prob, prob.init(), refs, steps=3, progress=False)
    assert res.status == "completed" and np.all(np.isfinite(res.history.total))


def test_second_call_does_not_recompile(lin, lin_s):
    _, _, held = lin
    prob, p0 = lin_s
    tn.evaluate(prob, p0, held)
    size = tn._loop._evaluate._cache_size()
    tn.evaluate(prob, p0._replace(log_q=p0.log_q + 1.0), held)
    assert tn._loop._evaluate._cache_size() == size


def test_hydraulic_paper_weights_are_the_law_41_43(hyd_plant):
    """At Q = Kp^2, P = 1 the tuned law ``-Kp q + u* + Kp x*`` is laws.lqt_simplified_law."""
    plant = hyd_plant
    prob = tn.hydraulic_problem(plant, extend=0.0)
    saw = lqt.references.sawtooth(DT, 4000)  # corners on the 100 Hz grid
    r = jnp.concatenate([saw, 0.3 + 0.5 * saw, 0.4 - saw], axis=1)[None]
    params = prob.init()
    _, ctrl, q0 = prob.controller(params, r)
    K = -plant.params.B / plant.params.D
    for i in range(3):
        law = laws.lqt_simplified_law(r[0, :, i:i + 1], DT, float(tn.to_kp(params)[i]),
                                      float(K[i]))
        # RK4 of (42) on the 100 Hz grid here, on the 1 kHz grid there: ~1e-5 apart (relative)
        np.testing.assert_allclose(ctrl.feedforward[0, :, i], law.feedforward[:, 0], rtol=0,
                                   atol=1e-4)
        np.testing.assert_allclose(ctrl.gains[:, i, i], law.feedback[0, 0])
    np.testing.assert_array_equal(q0, r[:, 0])


# ----------------------------------------------------------------------------- parameters
def test_params_round_trip():
    p = tn.init_params(lqt.Weights(Q=jnp.diag(jnp.array([1.0, 4.0])), P=2.0, S=[3.0, 5.0]), 2,
                       kp=7.0)
    np.testing.assert_allclose(jnp.exp(p.log_q), [1.0, 4.0])
    w = tn.to_weights(p)
    np.testing.assert_allclose(w.P, [2.0, 2.0])
    np.testing.assert_allclose(w.S, [3.0, 5.0])
    np.testing.assert_allclose(tn.to_kp(p), [7.0, 7.0])
    assert tn.init_params(lqt.Weights(1e4, 1.0), 2).log_s is None
    with pytest.raises(ValueError, match="diagonal"):
        tn.init_params(lqt.Weights(Q=jnp.ones((2, 2)), P=1.0), 2)
    with pytest.raises(ValueError, match="positive"):
        tn.init_params(lqt.Weights(Q=0.0, P=1.0), 2)
    assert tn.gradient_mode(tn.FORWARD_MAX_PARAMS) == "forward"
    assert tn.gradient_mode(tn.FORWARD_MAX_PARAMS + 1) == "reverse"
    assert tn.gradient_mode(3, "reverse") == "reverse"


def test_bad_inputs_raise_value_errors(lin, lin_s, hyd):
    prob, train, held = lin
    p0 = prob.init()
    cases = [
        ({"mode": "sideways"}, "mode must be one of"),
        ({"trainable": tn.TuningParams(True, None, None, None)}, "trainable must be a pytree"),
        ({"trainable": tn.TuningParams(True, 1, None, None)}, "Python bools"),
        ({"trainable": tn.TuningParams(False, False, None, None)}, "nothing to tune"),
        ({"batch_size": 9}, "batch_size"),
        ({"steps": 0}, "steps must be"),
    ]
    for kw, msg in cases:
        with pytest.raises(ValueError, match=msg):
            tn.tune(prob, p0, train, progress=False, **kw)
    with pytest.raises(ValueError, match="empty batch"):
        tn.tune(prob, p0, train[:0], progress=False)
    with pytest.raises(ValueError, match="empty batch"):
        tn.evaluate(prob, p0, train[:0])
    with pytest.raises(ValueError, match=r"shape \(B, N\+1, 2\)"):
        tn.tune(prob, p0, train[0], progress=False)
    with pytest.raises(ValueError, match=r"params.log_q must have shape \(2,\)"):
        tn.tune(prob, p0._replace(log_q=jnp.zeros(3)), train, progress=False)
    with pytest.raises(ValueError, match="TuningParams"):
        tn.tune(prob, {"log_q": p0.log_q}, train, progress=False)
    with pytest.raises(ValueError, match="has no Kp"):
        tn.evaluate(prob, p0._replace(log_kp=jnp.zeros(2)), held)
    hprob, htrain, _ = hyd
    with pytest.raises(ValueError, match=r"needs params\.log_kp"):
        tn.evaluate(hprob, hprob.init()._replace(log_kp=None), htrain)
    with pytest.raises(ValueError, match="multiple"):
        tn.evaluate(hprob, hprob.init(), htrain[:, :-5])
    sprob, sp0 = lin_s  # its forward gradient is compiled for the module already
    res = tn.tune(sprob, sp0, train, steps=1, progress=False)
    with pytest.raises(ValueError, match="were in the training batch"):
        tn.evaluate(sprob, res, jnp.concatenate([held[:1], train[1:2]]))
    with pytest.raises(ValueError, match="computed_torque_plant"):
        tn.computed_torque_problem(hprob, tau_max=1.0)
    with pytest.raises(ValueError, match="tau_max must be positive"):
        tn.computed_torque_problem(mp.computed_torque_plant(dt=DT), tau_max=(1.0, -1.0))
