"""Schemes: how time is discretised. One object per method, chosen once in ``lqt.solve``.

Both schemes reduce the tracking problem to the same per-step form, the *scattering* (or
"element") form of one step of the Hamiltonian system of the LQ problem, with costate
``λ = R x + h`` (so that ``u = -P^-1 B' λ``):

    x_{k+1} = A_e x_k - C_e λ_{k+1} + b_k,        λ_k = J_e x_k + A_e' λ_{k+1} - η_k,

``C_e = Lc Lc'`` and ``J_e`` symmetric PSD, and ``b_k = Bb [r_k; r_{k+1}]``,
``η_k = Eta [r_k; r_{k+1}]``. Eliminating ``λ = R x + h`` gives the Riccati recursion, the
adjoint recursion and the forward recursion that :mod:`lqtjax.core.riccati`,
:mod:`lqtjax.core.adjoint` and :mod:`lqtjax.core.forward` run, the same for both schemes; it is
also the
element of the parallel-in-time (associative) Riccati scan (Särkkä & García-Fernández, IEEE TAC
2023). A scheme owns what differs: the element, the infinite-horizon solution, the control law and
the cost.

- :class:`Continuous` (``method="continuous"``, the paper): the *exact* continuous-time solution of
  (15)-(19) for a reference that is a straight line between samples. One step of the Hamiltonian
  system ``z' = H z + E r(t)`` is one matrix exponential (:func:`lqtjax.core.numerics.ramp_step`),
  so
  R, G, h, x and u are exact at the samples for any dt (up to the conditioning of that
  exponential, see :data:`CONTINUOUS_RHO_DT_MAX`); a stiff terminal transient (large S) costs
  nothing extra. The cost (12) is the exact integral of the running cost along each step (a Van
  Loan Gramian).
- :class:`Discrete` (``method="discrete"``): the exact zero-order-hold problem of a sampled
  controller, ``J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k' Q e_k + u_k' P u_k)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from lqtjax.core import are
from lqtjax.core.discretize import zoh
from lqtjax.core.linalg import bmv, mv, quad
from lqtjax.core.numerics import expm_balanced, gramian, psd_factor, ramp_generator, ramp_step
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights

# Largest rho(H) * dt the continuous scheme admits, by dtype itemsize: rho is the spectral radius
# of the Hamiltonian [[A, -B P^-1 B'], [-D'QD, -A']]. The step's exponential has entries up to
# exp(rho dt), and the element is read off it by an inverse, so rounding grows like
# exp(2 rho dt) eps. Measured against solve_ivp (tests/test_schemes.py, 7 random plants and the
# reliability issue's example): the relative error in u stays below 7e-10 in float64 up to 6 (5.6e-8
# at 8) and below 6e-5 in float32 up to 3 (2.7e-4 at 4, 7e-3 at 5).
CONTINUOUS_RHO_DT_MAX = {8: 6.0, 4: 3.0}
# Relative slack of that decision: rho(H) is computed from the inputs as given (rounded to their
# dtype), so a problem built to sit exactly at the bound can come out a rounding above it; within
# this share of the bound it is admitted (the bound itself is a measured threshold, two digits).
CONTINUOUS_RHO_DT_RTOL = 1e-5


class Element(NamedTuple):
    """One step of the problem in scattering form (module docstring); constant in time.

    Attributes:
        A: ``(n, n)`` A_e.
        Lc: ``(n, q)`` factor of ``C_e = Lc Lc'``.
        J: ``(n, n)`` J_e, symmetric PSD.
        Bb: ``(n, 2p)`` ``b_k = Bb [r_k; r_{k+1}]``.
        Eta: ``(n, 2p)`` ``η_k = Eta [r_k; r_{k+1}]``.
    """

    A: Array
    Lc: Array
    J: Array
    Bb: Array
    Eta: Array


class Model(NamedTuple):
    """What a scheme prepares once per (plant, weights, dt); shared by the batch.

    Attributes:
        system: ``LinearSystem`` (the dtype of the solve).
        weights: ``Weights`` of full matrices.
        element: the step in scattering form.
        aux: scheme-specific arrays (a NamedTuple).
    """

    system: LinearSystem
    weights: Weights
    element: Element
    aux: tuple


class Gains(NamedTuple):
    """The control law of a scheme and the maps it evaluates it with.

    Attributes:
        G: ``(N+1, m, n)`` feedback gain (14) (discrete: of ``u_k = G_k x_k + F_k h_{k+1}``).
        F: ``(N+1, m, n)`` gain on the adjoint.
        lam: continuous only: ``(R0, Kx, Kh, Kr)``: ``λ_0 = R0 x_0 + h_0`` and, at the
            samples ``k = 1..N`` from the step before it (each ``(N, n, ...)``),
            ``λ_k = Kx[k-1] x_{k-1} + Kh[k-1] h_k + Kr[k-1] [r_{k-1}; r_k]``. Equal to
            ``R_k x_k + h_k``, but well conditioned when ``R_k`` is huge (a large terminal
            weight S: ``D'SD x_N - D'S r_N`` cancels catastrophically, this does not).
    """

    G: Array
    F: Array
    lam: tuple | None = None


def _sym(X):
    return 0.5 * (X + jnp.swapaxes(X, -1, -2))


class _ContinuousAux(NamedTuple):
    F: Array  # (m, n) -P^-1 B'
    Lw: Array  # (2n+2p, 2n+2p) factor of dt x the running-cost Gramian of one step


class _DiscreteAux(NamedTuple):
    dt: Array
    Ad: Array
    Bd: Array
    Pd: Array
    AdmI: Array  # Ad - I without cancellation


class Continuous:
    """The exact continuous-time scheme (the paper's problem, r linear between samples)."""

    name = "continuous"
    u_shift = 0  # u_k = G_k x_k + F h_k

    def prepare(self, system: LinearSystem, W: Weights, dt: float) -> Model:
        A, B, D = system
        n, p = A.shape[0], D.shape[0]
        F = -jnp.linalg.solve(W.P, B.T)  # (m, n), (13)
        H = jnp.block([[A, B @ F], [-D.T @ W.Q @ D, -A.T]])  # Hamiltonian of (15)-(19)
        E = jnp.concatenate([jnp.zeros((n, p), A.dtype), D.T @ W.Q])
        Phi, Gam = ramp_step(H, E, dt)  # z_{k+1} = Phi z_k + Gam rr_k, z = [x; λ]
        P12, P21, P22 = Phi[:n, n:], Phi[n:, :n], Phi[n:, n:]
        P22i = jnp.linalg.inv(P22)
        C = _sym(-P12 @ P22i)
        J = _sym(-P22i @ P21)
        g1, g2 = Gam[:n], Gam[n:]
        element = Element(A=P22i.T, Lc=psd_factor(C), J=J, Bb=g1 + C @ g2, Eta=P22i @ g2)
        # running cost 1/2 (e'Qe + u'Pu) along a step, w = [x; λ; r; Δr]
        Le = jnp.concatenate([-D, jnp.zeros((p, n), A.dtype), jnp.eye(p, dtype=A.dtype),
                              jnp.zeros((p, p), A.dtype)], axis=1)
        Lu = jnp.concatenate([jnp.zeros_like(F), F, jnp.zeros((F.shape[0], 2 * p), A.dtype)],
                             axis=1)
        M = Le.T @ W.Q @ Le + Lu.T @ W.P @ Lu
        Lw = psd_factor(dt * gramian(ramp_generator(H, E, dt), M))
        return Model(system, W, element, _ContinuousAux(F, Lw))

    def infinite(self, model: Model) -> tuple[Array, Array]:
        """Stabilising CARE solution of (15) and its certificate (:func:`are.care_certificate`)."""
        A, B, D = model.system
        W = model.weights
        X, ok = are.solve_continuous_are(A, B, D.T @ W.Q @ D, W.P, return_info=True)
        return _sym(X), ok

    def steady_adjoint(self, model: Model, X: Array, r: Array) -> Array:
        """Steady state of (17) under ``X`` for the reference held at ``r (p, B)``: ``(n, B)``."""
        A, B, D = model.system
        Acl = A + B @ (model.aux.F @ X)
        return jnp.linalg.solve(Acl.T, D.T @ model.weights.Q @ r)  # 0 = -Acl' h + D'Q r

    def gains(self, model: Model, R: Array) -> Gains:
        """(14): ``G_k = -P^-1 B' R_k``; ``F = -P^-1 B'``; and the costate maps of ``Gains``.

        From ``x_k = A x_{k-1} - C λ_k + b_{k-1}`` and ``λ_k = R_k x_k + h_k``:
        ``λ_k = (I + R_k C)^-1 (R_k (A x_{k-1} + b_{k-1}) + h_k)``, one pivoted solve per step.
        """
        F, el = model.aux.F, model.element
        G = jnp.einsum("mi,kin->kmn", F, R)
        n = R.shape[-1]
        C = el.Lc @ el.Lc.T
        K = jnp.linalg.solve(jnp.eye(n, dtype=R.dtype) + R[1:] @ C,
                             jnp.concatenate([R[1:], jnp.broadcast_to(jnp.eye(n, dtype=R.dtype),
                                                                      R[1:].shape)], axis=-1))
        K1, Kh = K[..., :n], K[..., n:]
        return Gains(G, jnp.broadcast_to(F, G.shape), (R[0], K1 @ el.A, Kh, K1 @ el.Bb))

    @staticmethod
    def costate(gains: Gains, x: Array, h: Array, r: Array) -> Array:
        """``λ = R x + h`` at the samples, ``(N+1, n, B)``, evaluated stably (see ``Gains``)."""
        R0, Kx, Kh, Kr = gains.lam
        rr = jnp.concatenate([r[:-1], r[1:]], axis=1)
        tail = bmv(Kx, x[:-1]) + bmv(Kh, h[1:]) + bmv(Kr, rr)
        return jnp.concatenate([mv(R0, x[:1]) + h[:1], tail], axis=0)

    def control(self, gains: Gains, x: Array, h: Array, r: Array) -> Array:
        """(13) ``u_k = -P^-1 B' λ_k``, ``λ_k = R_k x_k + h_k``; batch-last ``(N+1, m, B)``."""
        return mv(gains.F[0], self.costate(gains, x, h, r))

    def cost(self, model: Model, gains: Gains, x: Array, u: Array, h: Array, r: Array):
        """J of (12), exact for r linear between samples: ``(B,)`` from batch-last arrays.

        On each step the running cost is ``1/2 w' W w`` with ``w = [x_k; λ_k; r_k; Δr_k]`` and
        ``W`` the Gramian of the step; it is evaluated as ``|Lw' w|^2`` (no cancellation).
        """
        del u
        lam = self.costate(gains, x, h, r)[:-1]
        w = jnp.concatenate([x[:-1], lam, r[:-1], r[1:] - r[:-1]], axis=1)
        v = mv(model.aux.Lw.T, w)
        return 0.5 * jnp.sum(v * v, axis=(0, 1)) + _terminal_cost(model, x, r)

    # one step of the forward sweep (lqtjax.core.sweep): x_{k+1}, u and λ_{k+1} as the rows
    # of one product with [x_k; h_{k+1}; r_k; r_{k+1}] (one fused kernel a step, not six)
    u_ahead = 1  # step k gives u_{k+1}; u_0 comes from sweep_start

    def sweep_matrix(self, model: Model, gains: Gains, maps):
        """``(M, M_lam)``: ``M (N, n+m, 2n+2p)`` maps ``[x_k; h_{k+1}; r_k; r_{k+1}]`` to
        ``[x_{k+1}; u_{k+1}]``, ``M_lam (N, n, 2n+2p)`` to ``λ_{k+1}`` (the cost's)."""
        _, Kx, Kh, Kr = gains.lam
        lam = jnp.concatenate([Kx, Kh, Kr], axis=-1)
        M = jnp.concatenate([jnp.concatenate([maps.Phi, maps.fwd_h, maps.fwd_r], axis=-1),
                             jnp.einsum("mi,kij->kmj", gains.F[0], lam)], axis=1)
        return M, lam

    def sweep_const(self, model: Model, gains: Gains):
        """The constants of ``sweep_start``/``sweep_step``: ``(F, Lw', R0, n, m)``."""
        F = gains.F[0]
        return F, model.aux.Lw.T, gains.lam[0], F.shape[1], F.shape[0]

    def sweep_start(self, const, x0: Array, h0: Array):
        """``(state, u_0)``: the state is ``λ_0 = R_0 x_0 + h_0`` ``(n, B)``."""
        F, _, R0, _, _ = const
        lam = mv(R0, x0) + h0
        return lam, mv(F, lam)

    def sweep_step(self, const, out, x, lam, rr, *, want_cost):
        """From the rows ``out`` of step k: ``(λ_{k+1} or None, u_{k+1}, the running-cost term
        of step k (B,) or None)``."""
        _, LwT, _, n, m = const
        u, term = out[n:n + m], None
        if want_cost:
            p = rr.shape[0] // 2
            w = jnp.concatenate([x, lam, rr[:p], rr[p:] - rr[:p]], axis=0)
            v = mv(LwT, w)
            term = jnp.sum(v * v, axis=0)
            lam = out[n + m:]
        return lam, u, term

    def sweep_cost(self, model: Model, running: Array, x_N: Array, r_N: Array) -> Array:
        """J from the sweep's sum of the steps' terms ``(B,)``."""
        return 0.5 * running + terminal_cost(model, x_N, r_N)


class Discrete:
    """The exact zero-order-hold scheme of a sampled controller (``method="discrete"``)."""

    name = "discrete"
    u_shift = 1  # u_k = G_k x_k + F_k h_{k+1}

    def prepare(self, system: LinearSystem, W: Weights, dt: float) -> Model:
        A, B, D = system
        n, p = A.shape[0], D.shape[0]
        Ad, Bd = zoh(A, B, dt)
        Pd = dt * W.P
        Lp = jnp.linalg.cholesky(_sym(Pd))
        Lc = jnp.linalg.solve(Lp, Bd.T).T  # Bd Pd^-1 Bd' = Lc Lc'
        DQ = D.T @ W.Q
        element = Element(A=Ad, Lc=Lc, J=dt * (DQ @ D), Bb=jnp.zeros((n, 2 * p), A.dtype),
                          Eta=jnp.concatenate([dt * DQ, jnp.zeros_like(DQ)], axis=1))
        # Ad - I = A int_0^dt exp(A s) ds, read off exp([[A, I], [0, 0]] dt) without cancellation
        block = jnp.zeros((2 * n, 2 * n), A.dtype).at[:n, :n].set(A).at[:n, n:].set(
            jnp.eye(n, dtype=A.dtype))
        AdmI = A @ expm_balanced(block * dt)[:n, n:]
        return Model(system, W, element, _DiscreteAux(jnp.asarray(dt, A.dtype), Ad, Bd, Pd, AdmI))

    def infinite(self, model: Model) -> tuple[Array, Array]:
        """Stabilising DARE solution and its certificate (:func:`are.dare_certificate`)."""
        aux, el = model.aux, model.element
        X, ok = are.solve_discrete_are(aux.Ad, aux.Bd, el.J, aux.Pd, return_info=True)
        return _sym(X), ok

    def steady_adjoint(self, model: Model, X: Array, r: Array) -> Array:
        """Steady state of ``h = Acl' h - dt D'Q r`` for the reference held at ``r (p, B)``."""
        aux, el = model.aux, model.element
        p = r.shape[0]
        # I - Acl = -((Ad - I) + Bd G), G = -(Pd + Bd'X Bd)^-1 Bd'X Ad (an m x m SPD solve).
        # The equal (I + C X)^-1 (C X - (Ad - I)) solves with I + C X, whose condition grows
        # with the gains: u was 9e-8 off on a long-profile draw (q/p = 3e5, rho dt = 3660).
        BX = aux.Bd.T @ X
        G = -jnp.linalg.solve(_sym(aux.Pd + BX @ aux.Bd), BX @ aux.Ad)
        ImAcl = -(aux.AdmI + aux.Bd @ G)
        return jnp.linalg.solve(ImAcl.T, -el.Eta[:, :p] @ r)

    def gains(self, model: Model, R: Array) -> Gains:
        """``G_k = -(Pd + Bd' R_{k+1} Bd)^-1 Bd' R_{k+1} Ad``, ``F_k = -(...)^-1 Bd'``.

        ``G[N]``, ``F[N]`` repeat ``G[N-1]``, ``F[N-1]`` (no control acts after t_N).
        """
        aux = model.aux
        BR = jnp.einsum("im,kin->kmn", aux.Bd, R[1:])
        M = aux.Pd + jnp.einsum("kmn,nj->kmj", BR, aux.Bd)
        rhs = jnp.concatenate([jnp.einsum("kmn,nj->kmj", BR, aux.Ad),
                               jnp.broadcast_to(aux.Bd.T, BR.shape)], axis=-1)
        GF = -jnp.linalg.solve(M, rhs)
        n = aux.Ad.shape[0]
        G, F = GF[..., :n], GF[..., n:]
        return Gains(jnp.concatenate([G, G[-1:]]), jnp.concatenate([F, F[-1:]]))

    def control(self, gains: Gains, x: Array, h: Array, r: Array) -> Array:
        """``u_k = G_k x_k + F_k h_{k+1}``, ``u_N = u_{N-1}``; batch-last ``(N+1, m, B)``."""
        u = bmv(gains.G[:-1], x[:-1]) + bmv(gains.F[:-1], h[1:])
        return jnp.concatenate([u, u[-1:]], axis=0)

    def cost(self, model: Model, gains: Gains, x: Array, u: Array, h: Array, r: Array):
        """``J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k'Q e_k + u_k'P u_k)``: ``(B,)``."""
        del gains, h
        W, D = model.weights, model.system.D
        e = r[:-1] - mv(D, x[:-1])
        running = 0.5 * (quad(W.Q, e) + quad(W.P, u[:-1])).sum(axis=0)
        return model.aux.dt * running + _terminal_cost(model, x, r)

    u_ahead = 0  # step k gives u_k; u_N repeats u_{N-1}

    def sweep_matrix(self, model: Model, gains: Gains, maps):
        """``(M, None)``: ``M (N, n+m, 2n+2p)`` maps ``[x_k; h_{k+1}; r_k; r_{k+1}]`` to
        ``[x_{k+1}; u_k]``."""
        G, F = gains.G[:-1], gains.F[:-1]
        zero = jnp.zeros((*G.shape[:-1], maps.fwd_r.shape[-1]), G.dtype)
        return jnp.concatenate([jnp.concatenate([maps.Phi, maps.fwd_h, maps.fwd_r], axis=-1),
                                jnp.concatenate([G, F, zero], axis=-1)], axis=1), None

    def sweep_const(self, model: Model, gains: Gains):
        """The constants of ``sweep_start``/``sweep_step``: ``(Q, P, D, n, m)``."""
        W = model.weights
        return W.Q, W.P, model.system.D, gains.G.shape[-1], gains.G.shape[-2]

    def sweep_start(self, const, x0: Array, h0: Array):
        """``(state, None)``: the state is the last control ``(m, B)``."""
        del h0
        return jnp.zeros((const[4], x0.shape[-1]), x0.dtype), None

    def sweep_step(self, const, out, x, u_prev, rr, *, want_cost):
        """From the rows ``out`` of step k: ``(u_k, u_k, the running-cost term (B,) or None)``."""
        del u_prev
        Q, P, D, n, m = const
        u, term = out[n:n + m], None
        if want_cost:
            e = rr[:rr.shape[0] // 2] - mv(D, x)
            term = 0.5 * (quad(Q, e) + quad(P, u))
        return u, u, term

    def sweep_cost(self, model: Model, running: Array, x_N: Array, r_N: Array) -> Array:
        """J_d from the sweep's sum of the steps' terms ``(B,)``."""
        return model.aux.dt * running + terminal_cost(model, x_N, r_N)


def _terminal_cost(model: Model, x: Array, r: Array) -> Array:
    return terminal_cost(model, x[-1], r[-1])


def terminal_cost(model: Model, x_N: Array, r_N: Array) -> Array:
    """``1/2 e_N' S e_N``, ``e_N = r_N - D x_N``: ``(B,)`` from ``x_N (n, B)``, ``r_N (p, B)``."""
    e_N = r_N - mv(model.system.D, x_N[None])[0]
    return 0.5 * quad(model.weights.S, e_N)


SCHEMES = {"continuous": Continuous(), "discrete": Discrete()}
