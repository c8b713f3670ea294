"""iLQT through MJX (lqtjax/mjx/ilqt.py): the torque step against MuJoCo's C ``mj_step``, the
warm start against the plan's accelerations, and ``lqt.ilqt`` on the 2-link arm checked by an
independent first-order condition: ``jax.grad`` of the true cost through a rollout of
``mjx.step`` written here."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core import ilqt as I
from lqtjax.mjx import control as mc
from lqtjax.mjx import ilqt as mi
from lqtjax.mjx import plants as mp
from lqtjax.mjx.protocol import mjx

DT, N = 0.02, 40
PLANT = mp.computed_torque_plant("two_link", dt=DT)
STEP = mi.torque_step(PLANT, DT)  # module-level: ilqt's compiled solve is keyed on it
Q_ACC, P_ACC, S_END = 100.0, 0.01, 100.0


def _path():
    """A joint-space swing ``(N+1, 2)`` [rad] and the state at rest on its start."""
    t = np.linspace(0.0, 1.0, N + 1)[:, None]
    r = np.array([0.3, 1.2]) + 0.6 * np.sin(np.pi * t) * np.array([1.0, -0.8])
    return r, np.concatenate([r[0], [0.0, 0.0]])


def _mj_steps(model, x, taus, n_sub=1):
    """MuJoCo's C ``mj_step`` from ``x = [q; q']`` under each torque, held ``n_sub`` steps."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = x[:model.nv], x[model.nv:]
    out = [np.concatenate([d.qpos, d.qvel])]
    for tau in taus:
        d.qfrc_applied[:] = tau
        for _ in range(n_sub):
            mujoco.mj_step(model, d)
        out.append(np.concatenate([d.qpos, d.qvel]))
    return np.stack(out)


def test_torque_step_matches_mujoco_c_step():
    """Two substeps of 5 ms per 10 ms step, against C MuJoCo on the same model."""
    plant = mp.computed_torque_plant("two_link", dt=0.005)
    step = jax.jit(mi.torque_step(plant, 0.01))
    rng = np.random.default_rng(0)
    taus = rng.uniform(-5.0, 5.0, (6, 2))
    x = np.array([0.3, 1.2, 0.5, -0.4])
    want = _mj_steps(mp.load_model("two_link", 0.005), x, taus, n_sub=2)
    got = [x]
    for tau in taus:
        got.append(np.asarray(step(jnp.asarray(got[-1]), jnp.asarray(tau))))
    np.testing.assert_allclose(np.stack(got), want, rtol=1e-12, atol=1e-12)


def test_warm_start_gives_the_plans_accelerations():
    """One mj_step per sample from a plan state under the warm-start torque: the velocity
    changes by dt u_k (inverse dynamics of the plan)."""
    r, x0 = _path()
    sol = lqt.solve(mc.tracking_system(PLANT), lqt.Weights(Q_ACC, P_ACC, S_END), r, DT, x0,
                    method="discrete")
    tau = np.asarray(mi.warm_start(PLANT, sol.x, sol.u))
    assert tau.shape == (N, 2)
    model = mp.load_model("two_link", DT)
    x = np.asarray(sol.x)
    acc = np.stack([(_mj_steps(model, x[k], tau[k:k + 1])[1, 2:] - x[k, 2:]) / DT
                    for k in range(0, N, 7)])
    np.testing.assert_allclose(acc, np.asarray(sol.u)[:N:7], rtol=1e-9,
                               atol=1e-9 * np.abs(sol.u).max())


def test_warm_start_rejects_bad_input():
    with pytest.raises(ValueError, match="x must have shape"):
        mi.warm_start(PLANT, np.zeros((N + 1, 3)), np.zeros((N, 2)))
    with pytest.raises(ValueError, match="u must have shape"):
        mi.warm_start(PLANT, np.zeros((N + 1, 4)), np.zeros((N - 3, 2)))
    with pytest.raises(ValueError, match="space='joint'"):
        mi.warm_start(mp.computed_torque_plant("two_link", space="task"), np.zeros((N + 1, 4)),
                      np.zeros((N, 2)))
    with pytest.raises(ValueError, match="multiple"):
        mi.torque_step(PLANT, 0.03)


def _true_cost(W, r):
    """J(tau) of ``lqt.ilqt``'s definition through a ``mjx.step`` rollout written here."""
    m, d0, Q, P, S = PLANT.model, PLANT.data, *W

    def J(tau, x0):
        def one(d, u):
            d = mjx.step(m, d.replace(qfrc_applied=u))
            return d, d.qpos

        _, q = jax.lax.scan(one, d0.replace(qpos=x0[:2], qvel=x0[2:]), tau)
        e = jnp.concatenate([x0[None, :2], q]) - r
        run = Q * jnp.sum(e[:-1] ** 2) + P * jnp.sum(tau**2)
        return 0.5 * (run + S * jnp.sum(e[-1] ** 2))

    return J


@pytest.mark.long  # about 100 s cold on a loaded 2-core CPU (two MJX compiles), 1 s cached
def test_ilqt_through_mjx_is_a_first_order_optimum():
    """From the inverse-dynamics warm start: status 0 in a few iterations; the gradient of the
    true cost (independent rollout) vanishes relative to the warm start's; the cost drops."""
    r, x0 = _path()
    sol0 = lqt.solve(mc.tracking_system(PLANT), lqt.Weights(Q_ACC, P_ACC, S_END), r, DT, x0,
                     method="discrete")
    tau0 = mi.warm_start(PLANT, sol0.x, sol0.u)
    W = lqt.Weights(DT * Q_ACC, DT * P_ACC, S_END)  # torque weight: P_tau = P_acc (1/(N m)^2)
    sol = lqt.ilqt(STEP, W, r, x0, tau0, output=mi.joint_output(PLANT))
    assert int(sol.status) == I.CONVERGED
    assert 1 <= int(sol.iterations) <= 10
    J = jax.jit(jax.value_and_grad(_true_cost(W, r)))
    J0, g0 = J(tau0, jnp.asarray(x0))
    J1, g1 = J(sol.u, jnp.asarray(x0))
    assert float(J1) < float(J0)
    np.testing.assert_allclose(float(J1), float(sol.cost), rtol=1e-10)
    assert float(jnp.linalg.norm(g1)) < 1e-6 * float(jnp.linalg.norm(g0))
