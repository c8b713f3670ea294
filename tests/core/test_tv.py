"""``lqt.solve_tv`` (lqtjax/core/tv.py): the time-varying discrete LQT.

Against a dense KKT solve of the stacked problem (tests/exact.py::tv_kkt), against
``lqt.solve(method="discrete")`` for a constant plant, batched plants against separate solves,
gradients against central differences, float32, status bits and shape errors.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from exact import tv_kkt

import lqtjax as lqt

N, n, m, p = 30, 4, 2, 3


def _spd(rng, k, scale, steps=None):
    shape = (k, k) if steps is None else (steps, k, k)
    L = rng.standard_normal(shape)
    return scale * (L @ np.swapaxes(L, -1, -2)) + 0.1 * scale * np.eye(k)


def random_tv(seed, batch=3):
    """Random A_k near I, B_k, c_k, per-step D, Q (N+1 samples), P, u_ref; refs and x0."""
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.15 * rng.standard_normal((N, n, n))
    B = 0.3 * rng.standard_normal((N, n, m))
    c = 0.1 * rng.standard_normal((N, n))
    D = rng.standard_normal((N + 1, p, n))
    Q = _spd(rng, p, 1.0, N + 1)
    P = _spd(rng, m, 0.1, N)
    S = _spd(rng, p, 2.0)
    r = np.cumsum(0.3 * rng.standard_normal((batch, N + 1, p)), axis=1)
    x0 = rng.standard_normal((batch, n))
    u_ref = 0.5 * rng.standard_normal((batch, N, m))
    return lqt.TVSystem(A, B, D, c), lqt.Weights(Q, P, S), r, x0, u_ref


def _rel(a, b):
    return np.abs(np.asarray(a) - b).max() / np.abs(b).max()


def test_equals_dense_kkt():
    system, W, r, x0, u_ref = random_tv(0)
    sol = lqt.solve_tv(system, W, r, x0, u_ref=u_ref)
    assert sol.x.shape == (3, N + 1, n) and sol.u.shape == (3, N, m)
    assert sol.K.shape == (N, m, n) and sol.k.shape == (3, N, m) and sol.cost.shape == (3,)
    assert sol.R.shape == (N + 1, n, n) and sol.h.shape == (3, N + 1, n)
    np.testing.assert_array_equal(sol.status, 0)
    S_N = W.S + W.Q[N]  # Q at the (N+1)-th sample joins S
    for b in range(3):
        x, u, J = tv_kkt(system.A, system.B, system.c, system.D, W.Q[:N], W.P, S_N, r[b],
                         x0[b], u_ref[b])
        assert _rel(sol.x[b], x) < 1e-9 and _rel(sol.u[b], u) < 1e-9
        np.testing.assert_allclose(sol.cost[b], J, rtol=1e-9)
    # u = K x + k, y = D x, and the costate identities hold on the solution
    np.testing.assert_allclose(np.einsum("kmn,bkn->bkm", sol.K, sol.x[:, :N]) + sol.k, sol.u,
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol.y, np.einsum("kpn,bkn->bkp", system.D, sol.x), atol=1e-12)


def test_constant_plant_equals_discrete_solve():
    rng = np.random.default_rng(1)
    A = 0.8 * rng.standard_normal((n, n))
    B, D = rng.standard_normal((n, m)), rng.standard_normal((p, n))
    Q, P, S, dt = _spd(rng, p, 5.0), _spd(rng, m, 0.1), _spd(rng, p, 3.0), 0.05
    r = np.cumsum(0.3 * rng.standard_normal((2, N + 1, p)), axis=1)
    x0 = rng.standard_normal((2, n))
    ref = lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(Q, P, S), r, dt, x0,
                    method="discrete", horizon="finite")
    Ad, Bd = (np.asarray(a) for a in lqt.zoh(A, B, dt))
    system = lqt.TVSystem(np.broadcast_to(Ad, (N, n, n)), np.broadcast_to(Bd, (N, n, m)), D)
    sol = lqt.solve_tv(system, lqt.Weights(dt * Q, dt * P, S), r, x0)
    assert _rel(sol.x, np.asarray(ref.x)) < 1e-10
    assert _rel(sol.u, np.asarray(ref.u[:, :N])) < 1e-10  # lqt.solve's u_N repeats u_{N-1}
    np.testing.assert_allclose(sol.cost, ref.cost, rtol=1e-10)
    assert _rel(sol.K, np.asarray(ref.G[:N])) < 1e-10
    assert _rel(sol.R, np.asarray(ref.R)) < 1e-10
    assert _rel(sol.h, np.asarray(ref.h)) < 1e-10  # the same costate R x + h
    assert _rel(sol.k, np.asarray(lqt.feedforward(ref))[:, :N]) < 1e-10


def test_batched_plants_equal_separate_solves():
    system, W, r, x0, u_ref = random_tv(2, batch=2)
    rng = np.random.default_rng(3)
    A2 = np.stack([system.A, system.A + 0.1 * rng.standard_normal((N, n, n))])
    c2 = np.stack([system.c, -system.c])
    batched = lqt.TVSystem(A2, system.B, system.D, c2)
    sol = lqt.solve_tv(batched, W, r, x0, u_ref=u_ref)
    assert sol.K.shape == (2, N, m, n) and sol.R.shape == (2, N + 1, n, n)
    for b in range(2):
        one = lqt.solve_tv(lqt.TVSystem(A2[b], system.B, system.D, c2[b]), W, r[b], x0[b],
                           u_ref=u_ref[b])
        for name in ("x", "u", "k", "K", "R", "h", "cost"):
            np.testing.assert_allclose(getattr(sol, name)[b], getattr(one, name), rtol=1e-12,
                                       atol=1e-12, err_msg=name)
    # a plant batch (2, 1) broadcasts against references (1, 3): a (2, 3) batch
    r3 = np.stack([r[0], r[1], r[0] + 1.0])[None]
    grid = lqt.solve_tv(lqt.TVSystem(A2[:, None], system.B, system.D), W, r3)
    assert grid.x.shape == (2, 3, N + 1, n) and grid.K.shape == (2, 3, N, m, n)
    one = lqt.solve_tv(lqt.TVSystem(A2[1], system.B, system.D), W, r3[0, 2])
    np.testing.assert_allclose(grid.x[1, 2], one.x, rtol=1e-12, atol=1e-12)


def test_gradients_match_central_differences():
    system, W, r, x0, u_ref = random_tv(4, batch=1)
    r, x0, u_ref = r[0], x0[0], u_ref[0]

    def J(scale, c):
        return lqt.solve_tv(system._replace(c=c), W._replace(Q=scale * W.Q), r, x0,
                            u_ref=u_ref).cost

    c = jnp.asarray(system.c)
    g_s, g_c = jax.grad(J, argnums=(0, 1))(1.0, c)
    eps = 1e-5
    fd_s = (J(1.0 + eps, c) - J(1.0 - eps, c)) / (2 * eps)
    np.testing.assert_allclose(g_s, fd_s, rtol=1e-6)
    rng = np.random.default_rng(5)
    for _ in range(2):
        d = rng.standard_normal(c.shape)
        fd = (J(1.0, c + eps * d) - J(1.0, c - eps * d)) / (2 * eps)
        np.testing.assert_allclose(jnp.vdot(g_c, d), fd, rtol=1e-6)


def test_defaults_and_no_recompile():
    """Scalar weights, constant D, no x0, c or u_ref; new values of the same shapes reuse the
    compiled solve."""
    from lqtjax.core import tv

    system, _, r, _, _ = random_tv(9)
    simple = lqt.TVSystem(system.A, system.B, system.D[0])
    sol = lqt.solve_tv(simple, lqt.Weights(1.0, 0.1), r[0])
    x, u, J = tv_kkt(system.A, system.B, np.zeros((N, n)),
                     np.broadcast_to(system.D[0], (N + 1, p, n)),
                     np.broadcast_to(np.eye(p), (N, p, p)), np.broadcast_to(0.1 * np.eye(m),
                                                                            (N, m, m)),
                     np.zeros((p, p)), r[0], np.zeros(n), np.zeros((N, m)))
    assert _rel(sol.x, x) < 1e-9 and _rel(sol.u, u) < 1e-9
    np.testing.assert_allclose(sol.cost, J, rtol=1e-9)
    before = tv._solve_tv._cache_size()
    lqt.solve_tv(simple._replace(A=system.A * 0.9), lqt.Weights(2.0, 0.3), r[1])
    assert tv._solve_tv._cache_size() == before


def test_float32_stays_float32():
    system, W, r, x0, u_ref = random_tv(6)
    f32 = [np.asarray(a, np.float32) for a in (*system, *W, r, x0, u_ref)]
    sol32 = lqt.solve_tv(lqt.TVSystem(*f32[:4]), lqt.Weights(*f32[4:7]), f32[7], f32[8],
                         u_ref=f32[9])
    assert all(a.dtype == jnp.float32 for a in jax.tree.leaves(sol32._replace(status=None)))
    assert sol32.status.dtype == jnp.int32
    sol64 = lqt.solve_tv(system, W, r, x0, u_ref=u_ref)
    assert _rel(sol32.x, np.asarray(sol64.x)) < 1e-3
    np.testing.assert_allclose(sol32.cost, sol64.cost, rtol=1e-3)


def test_status_bits_under_jit_and_raise_eagerly():
    system, W, r, x0, _ = random_tv(7)
    status = jax.jit(lambda r, c, x0, P: lqt.solve_tv(system._replace(c=c), W._replace(P=P),
                                                      r, x0).status)
    bits = lqt.core.solve
    r_bad, c_bad, x0_bad, P_bad = r.copy(), np.array(system.c), x0.copy(), np.array(W.P)
    r_bad[1, 5, 0], c_bad[3, 1], x0_bad[2, 0] = np.nan, np.inf, np.nan
    P_bad[4] = -P_bad[4]
    good = (r, system.c, x0, W.P)
    np.testing.assert_array_equal(status(*good), 0)
    np.testing.assert_array_equal(status(r_bad, *good[1:]),
                                  [0, bits.STATUS_REFERENCE_NONFINITE, 0])
    np.testing.assert_array_equal(status(r, c_bad, x0, W.P), bits.STATUS_MODEL_NONFINITE)
    np.testing.assert_array_equal(status(r, system.c, x0_bad, W.P),
                                  [0, 0, bits.STATUS_X0_NONFINITE])
    assert np.all(status(*good[:3], P_bad) & bits.STATUS_WEIGHTS_INVALID)  # (+ 4 if it overflows)
    with pytest.raises(ValueError, match="reference contains NaN"):
        lqt.solve_tv(system, W, r_bad, x0)
    with pytest.raises(ValueError, match="weights are invalid"):
        lqt.solve_tv(system, W._replace(P=P_bad), r, x0)
    # lqt.check after a jitted solve_tv names solve_tv and the paths affected
    sol = jax.jit(lambda r: lqt.solve_tv(system, W, r, x0))(r_bad)
    with pytest.raises(ValueError, match=r"^lqtjax.solve_tv: 1 of 3 references failed: "
                                         "reference contains NaN"):
        lqt.check(sol)


@pytest.mark.parametrize("field, bad, name", [
    ("A", np.zeros((N, n, n + 1)), "system.A"),
    ("B", np.zeros((N - 1, n, m)), "system.B"),
    ("D", np.zeros((N, p, n)), "system.D"),
    ("c", np.zeros((N, n + 1)), "system.c"),
    ("r", np.zeros((3, N, p)), "reference"),
    ("x0", np.zeros((3, n - 1)), "x0"),
    ("u_ref", np.zeros((N + 1, m)), "u_ref"),
    ("Q", np.zeros((N - 1, p, p)), "weights.Q"),
    ("P", np.zeros((N + 1, m, m)), "weights.P"),
    ("S", np.zeros((N, p, p)), "weights.S"),
    ("batch", np.zeros((2, N, n, n)), "batch axes"),
])
def test_bad_shapes_raise(field, bad, name):
    system, W, r, x0, u_ref = random_tv(8)
    args = dict(system=system, weights=W, reference=r, x0=x0, u_ref=u_ref)
    if field in ("A", "B", "D", "c"):
        args["system"] = system._replace(**{field: bad})
    elif field == "batch":
        args["system"] = system._replace(A=bad)  # plant batch 2 against 3 references
    elif field in ("Q", "P", "S"):
        args["weights"] = W._replace(**{field: bad})
    else:
        args[{"r": "reference"}.get(field, field)] = bad
    with pytest.raises(ValueError, match=name) as err:
        lqt.solve_tv(args.pop("system"), args.pop("weights"), args.pop("reference"),
                     args.pop("x0"), u_ref=args.pop("u_ref"))
    if field != "batch":
        assert str(bad.shape) in str(err.value)  # the actual shape is in the message
