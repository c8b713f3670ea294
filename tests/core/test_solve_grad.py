"""jax.grad / jax.jacrev / jax.jacfwd of solve against central finite differences.

Losses: the cost J (sol.cost) and a tracking loss mean((y - r)^2), with respect to the diagonals
of Q, P, S and to the reference (directional derivatives along random directions). The problem
and grid are those of tests/test_solve_batch.py (shared primal compilations).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt

DT, N = 0.01, 50
SYSTEM = lqt.systems.double_integrator(2)
X0 = jnp.array([0.05, -0.1, 0.2, 0.0])
CASES = [("continuous", "finite"), ("discrete", "finite"), ("continuous", "infinite")]
FD_REL_STEP = 1e-5


def make_params():
    rng = np.random.default_rng(4)
    r = np.cumsum(rng.standard_normal((N + 1, 2)) * 0.05, axis=0) + np.sin(
        np.linspace(0, 3, N + 1))[:, None]
    return {"q": jnp.array([400.0, 100.0]), "p": jnp.array([1.0, 2.0]),
            "s": jnp.array([30.0, 10.0]), "r": jnp.asarray(r)}


def losses(params, method, horizon):
    sol = lqt.solve(SYSTEM, lqt.Weights(params["q"], params["p"], params["s"]), params["r"], DT,
                    X0, method=method, horizon=horizon)
    return jnp.stack([sol.cost, jnp.mean((sol.y - params["r"]) ** 2)])


def central_difference(f, params, direction):
    """(f(p + h v) - f(p - h v)) / 2h along ``direction`` (a dict over the parameters), with
    the step relative to each parameter's scale."""
    steps = {k: FD_REL_STEP * float(jnp.abs(params[k]).max()) for k in params}
    plus = {k: params[k] + steps[k] * direction[k] for k in params}
    minus = {k: params[k] - steps[k] * direction[k] for k in params}
    return (np.asarray(f(plus)) - np.asarray(f(minus))) / 2, steps


def assert_close(got, want, what):
    got, want = np.asarray(got), np.asarray(want)
    err = np.abs(got - want).max() / np.abs(want).max()
    assert err < 1e-5, (what, err, got, want)


@pytest.fixture(scope="module")
def params():
    return make_params()


@pytest.fixture(scope="module")
def jacobians(params):
    """jax.jacrev of [cost, tracking] per (method, horizon), computed once."""
    cache = {}

    def get(method, horizon):
        if (method, horizon) not in cache:
            cache[method, horizon] = jax.jacrev(lambda p: losses(p, method, horizon))(params)
        return cache[method, horizon]

    return get


@pytest.mark.parametrize(("method", "horizon"), CASES)
def test_jacrev_matches_finite_differences(params, jacobians, method, horizon):
    def f(p):
        return losses(p, method, horizon)

    jac = jacobians(method, horizon)  # (2, ...) per parameter: [cost, tracking]
    # random directions in the whole parameter space (q, p, s and r together), each
    # parameter's part scaled to its FD step: d/dt f(p + t v) vs J v. One parameter alone
    # along the same directions too, so that a wrong block cannot hide behind the others.
    rng = np.random.default_rng(5)
    for only in (None, "q", "p", "s", "r"):
        v = {k: rng.standard_normal(np.shape(params[k])) if only in (None, k)
             else np.zeros(np.shape(params[k])) for k in params}
        fd, steps = central_difference(f, params, v)
        ad = sum(steps[k] * np.tensordot(np.asarray(jac[k]), v[k], axes=v[k].ndim)
                 for k in params)
        assert_close(ad, fd, (method, horizon, only))
    if horizon == "infinite":  # S does not enter the design, only the reported cost
        sol = lqt.solve(SYSTEM, lqt.Weights(params["q"], params["p"], params["s"]), params["r"],
                        DT, X0, method=method, horizon=horizon)
        e_N = np.asarray(params["r"][-1] - SYSTEM.D @ sol.x[-1])
        np.testing.assert_allclose(jac["s"][0], 0.5 * e_N**2, rtol=1e-8)


def test_grad_and_jacfwd_agree_with_jacrev(params, jacobians):
    """jax.grad of each scalar loss, and forward mode, against the reverse-mode Jacobian."""
    method, horizon = "continuous", "finite"
    jac = jacobians(method, horizon)
    g = jax.grad(lambda p: losses(p, method, horizon)[1])(params)
    fwd = jax.jacfwd(lambda p: losses(p, method, horizon))(params)
    for key in params:
        scale = float(np.abs(jac[key]).max())
        np.testing.assert_allclose(g[key], jac[key][1], rtol=1e-10, atol=1e-12 * scale)
        np.testing.assert_allclose(fwd[key], jac[key], rtol=1e-9, atol=1e-11 * scale)
