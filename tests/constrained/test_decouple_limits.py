"""solve_constrained per axis (lqtjax.constrained.axes) against the coupled solve and the dense
QP (issue 19): equal optima, the full problem's shapes and status, warm starts both ways.

Each distinct solve compiles for some 15-30 s on 2 busy cores: the default run keeps the 2-axis
double integrator (axes with different limits: one factorisation per axis) and a float32 case
(equal axes: one shared factorisation); the 3-axis triple integrator with a 2-d batch runs with
LQTJAX_CONSTRAINED=full (make test-limits)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_constrained import TIGHT, _dense_qp, full

import lqtjax as lqt
from lqtjax import constrained as C
from lqtjax.constrained import axes

N, DT = 40, 0.1
WP = jnp.array([[0.0, 0.0, 0.0], [1.0, 0.5, -0.5], [1.5, 1.0, 0.0]])


def _case(dof, order, dtype=jnp.float64, batch=(), same=False):
    """``dof`` axes of a double (order 2) or triple (3) integrator, tight limits, arrival;
    the double's velocity limits differ per axis unless ``same``."""
    make = lqt.systems.double_integrator if order == 2 else lqt.systems.triple_integrator
    system = make(dof, dtype=dtype)
    ref = lqt.references.waypoint_path(WP[:, :dof], 0.5, DT, N).astype(dtype)
    ref = jnp.broadcast_to(ref, (*batch, *ref.shape)) * jnp.linspace(
        1.0, 0.8, int(np.prod(batch, dtype=int))).reshape(*batch, 1, 1).astype(dtype)
    vmax = 0.6 if same else np.array([0.6, 0.7, 0.6][:dof])  # different: blocks not identical
    lim = (dict(vmax=vmax, amax=2.0) if order == 2 else dict(vmax=0.6, amax=2.0, jmax=15.0))
    limits = C.derivative_limits(system, **lim)
    term = C.arrival(system, ref, tol=1e-2)
    x0 = lqt.rest_state(system, ref[..., 0, :])
    return system, lqt.Weights(Q=1e3, P=1e-2), ref, limits, term, x0


def _both(case, settings=TIGHT):
    system, W, ref, limits, term, x0 = case
    kw = dict(terminal=term, settings=settings)
    return (C.solve_constrained(system, W, ref, DT, limits, x0, decouple=False, **kw),
            C.solve_constrained(system, W, ref, DT, limits, x0, decouple=True, **kw))


@pytest.fixture(scope="module")
def double2():
    case = _case(2, 2)
    return case, *_both(case)


@pytest.fixture(scope="module")
def triple3():
    case = _case(3, 3, batch=(2, 1))
    return case, *_both(case)


def _oracle(case, index=()):
    system, W, ref, limits, term, x0 = case
    term_i = term._replace(target=term.target[index])
    return _dense_qp(system, W, np.asarray(ref[index]), np.asarray(x0[index]), DT, limits,
                     term_i)


@pytest.mark.parametrize("name", ["double2", pytest.param("triple3", marks=full)])
def test_decoupled_equals_coupled_and_the_dense_qp(name, request):
    case, cpl, dec = request.getfixturevalue(name)
    for sol in (cpl, dec):
        assert np.all(np.asarray(sol.status) == C.SOLVED) and np.all(sol.feasible)
    paths = [()] if name == "double2" else [(0, 0), (1, 0)]
    for index in paths:
        x, u = _oracle(case, index)
        for sol in (cpl, dec):
            np.testing.assert_allclose(sol.u[index][:-1], u, atol=1e-6 * np.abs(u).max())
            np.testing.assert_allclose(sol.x[index], x, atol=1e-6 * np.abs(x).max())
    np.testing.assert_allclose(dec.u, cpl.u, atol=2e-6 * np.abs(cpl.u).max())
    np.testing.assert_allclose(dec.y, cpl.y, atol=2e-6 * np.abs(cpl.y).max())


@full
def test_shapes_status_and_warm_start_per_axis(triple3):
    case, cpl, dec = triple3
    n, c = 9, case[3].Cx.shape[0]
    assert dec.x.shape == cpl.x.shape == (2, 1, N + 1, n) and dec.u.shape == (2, 1, N + 1, 3)
    assert dec.y.shape == (2, 1, N + 1, 3) and dec.status.shape == dec.iterations.shape == (2, 1)
    assert dec.warm.z.shape == cpl.warm.z.shape == (2, 1, N, c)
    assert dec.warm.rung.shape == (2, 1, 3) and cpl.warm.rung.shape == (2, 1)
    assert dec.feasible.dtype == bool and np.all(dec.reason == C.FEASIBLE)


@full
@pytest.mark.parametrize("start", ["decoupled", "coupled"])
def test_warm_start_round_trips(double2, start):
    """A converged solve's warm start, decoupled or coupled, restarts either solve near its end."""
    (system, W, ref, limits, term, x0), cpl, dec = double2
    warm = (dec if start == "decoupled" else cpl).warm
    for decouple, first in ((True, dec), (False, cpl)):
        again = C.solve_constrained(system, W, ref, DT, limits, x0, terminal=term,
                                    warm_start=warm, settings=TIGHT, decouple=decouple)
        assert int(again.status) == C.SOLVED
        assert int(again.iterations) < int(first.iterations)
        np.testing.assert_allclose(again.u, first.u, atol=1e-6 * np.abs(first.u).max())


def _mixing(limits):
    """A limit row on both axes' velocities: the axes are coupled."""
    Cx = np.asarray(limits.Cx).copy()
    Cx[0] = Cx[0] + 0.1 * Cx[1]
    return limits._replace(Cx=jnp.asarray(Cx))


def test_coupled_problems_are_not_decoupled(double2):
    (system, W, ref, limits, term, x0), _, _ = double2
    Wq = lqt.Weights(Q=jnp.array([[1e3, 10.0], [10.0, 1e3]]), P=1e-2)
    for why, (Wi, lim) in {"connect every state": (Wq, limits),
                           "limit row 0 touches 2 blocks": (W, _mixing(limits))}.items():
        assert why in axes.plan(system, Wi, lim.Cx, lim.Cu, term.C)
        with pytest.raises(ValueError, match=f"does not separate into axes: .*{why}"):
            C.solve_constrained(system, Wi, ref, DT, lim, x0, terminal=term, decouple=True)
    bad = term._replace(C=term.C.at[0, 1].set(1.0))
    assert "terminal row 0 touches 2 blocks" in axes.plan(system, W, limits.Cx, limits.Cu, bad.C)
    # "auto" solves coupled: the same compiled coupled solve, one rung per path
    sol = C.solve_constrained(system, W, ref, DT, _mixing(limits), x0, terminal=term,
                              settings=TIGHT, decouple="auto")
    assert sol.warm.rung.shape == () and int(sol.status) in (C.SOLVED, C.PRIMAL_INFEASIBLE)
    auto = C.solve_constrained(system, W, ref, DT, limits, x0, terminal=term, settings=TIGHT,
                               decouple="auto")
    assert auto.warm.rung.shape == (2,)  # separable: per axis
    with pytest.raises(ValueError, match="decouple must be 'auto', True or False"):
        C.solve_constrained(system, W, ref, DT, limits, x0, decouple="yes")
    with pytest.raises(ValueError, match="decouple must be"):
        C.solve_constrained(system, W, ref, DT, limits, x0, decouple=1)


def test_traced_structure_is_solved_coupled():
    system, W, _, limits, term, _ = _case(2, 2)
    seen = []

    def f(A):
        seen.append(axes.plan(system._replace(A=A), W, limits.Cx, limits.Cu, term.C))
        return A

    jax.make_jaxpr(f)(system.A)
    assert "traced" in seen[0]


def test_float32_converges_and_keeps_the_batch_shape():
    system, W, ref, limits, term, x0 = _case(2, 2, jnp.float32, batch=(2,), same=True)
    split = axes.plan(system, W, limits.Cx, limits.Cu, term.C)
    assert split.n_blocks == 2 and len(split.groups) == 1
    sol = C.solve_constrained(system, W, ref, DT, limits, x0, terminal=term, decouple=True)
    assert sol.u.dtype == sol.x.dtype == jnp.float32
    assert sol.x.shape == (2, N + 1, 4) and sol.u.shape == (2, N + 1, 2)
    assert sol.y.shape == (2, N + 1, 2) and sol.status.shape == sol.violation.shape == (2,)
    assert sol.warm.rung.shape == (2, 2) and sol.warm.z.shape == (2, N, 4)
    assert np.all(np.asarray(sol.status) == C.SOLVED) and np.all(sol.feasible)
    case64 = _case(2, 2, batch=(2,), same=True)
    _, u = _oracle(case64, (1,))
    np.testing.assert_allclose(sol.u[1, :-1], u, atol=3e-2 * np.abs(u).max())
