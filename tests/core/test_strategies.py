"""strategy="parallel" (associative scans) and "blocked" (two-level scans) give "sequential"'s
solution and its gradients.

Random coupled plants (seeded numpy): A = M - (max Re eig(M) + 1/2) I is Hurwitz, so (A, B) is
stabilisable and (A, D'QD) detectable for any draw (infinite horizons well posed; checked with
scipy's CARE anyway); Q, P, S random SPD, S > 0, x0 != 0, a batch of 3 references.

Compile time dominates this file (about 5-15 s per (method, horizon, strategy, dtype) on a 2-core
CPU), so the solves of one plant are compiled together in one ``jax.jit`` (``lqt.solve`` works
under ``jit``; its entry value checks are then skipped, so every status is checked here instead):

- plant 4 (n=4, m=2, p=2): in float64 both strategies on the finite horizon of both methods
  (where the Riccati pass itself is the strategy's scan) and the continuous infinite horizon
  (the constant-map passes, which the discrete and the paper's infinite horizons share); every
  method x horizon under ``LQTJAX_LONG=1`` (``make test-long``); and ``strategy="auto"``
  (bitwise sequential on CPU); in float32 the same three cases, against float32 sequential and
  float64 sequential;
- plant 2 (n=2, m=1, p=1): gradients of the summed cost (continuous, finite) w.r.t. the scalar Q,
  P and the reference, parallel vs sequential and vs central finite differences, and the primal
  fields of that solve.

N = 40 is neither a square nor a power of 2 (blocked: L = 7, K = 6, so two padded steps are
exercised; parallel: the associative scans' odd-length levels). The property does not depend on
N; the parallel strategy's adjoint and forward scans still compile longer at larger N: keep N small.
The error measure is ``max|a - b| / max|b|`` over the whole field.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import lqtjax as lqt

N, DT = 40, 0.02
METHODS = ("continuous", "discrete")
HORIZONS = ("finite", "infinite", "infinite_paper")
FIELDS = ("x", "u", "h", "R", "G", "cost")
TOL64 = 1e-10
ALT = ("parallel", "blocked")  # each compared with sequential
TOL32 = 1e-5  # float32 parallel vs float32 sequential
# float32 parallel vs float64 sequential: the float32 solution's own error, eps = 1.2e-7 times
# the conditioning of the recursions. Measured (the table test_parallel_equals_sequential_float32
# prints): up to 7e-6 (n = 4, N = 200; smaller at N = 40); 1e-4 leaves a margin of 15 for
# other draws.
TOL32_VS64 = 1e-4


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def draw(seed, n, m, p):
    """A random coupled, Hurwitz plant with SPD weights, 3 references and 3 initial states."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n))
    A = M - (np.max(np.linalg.eigvals(M).real) + 0.5) * np.eye(n)
    B = rng.standard_normal((n, m))
    D = rng.standard_normal((p, n))

    def spd(k, scale):
        X = rng.standard_normal((k, k))
        return scale * (X @ X.T / k + 0.5 * np.eye(k))

    Q, P, S = spd(p, 20.0), spd(m, 1.0), spd(p, 5.0)
    t = DT * np.arange(N + 1)
    r = (np.sin(t[None, :, None] * rng.uniform(0.5, 2.0, (3, 1, p)) + rng.uniform(0, 3, (3, 1, p)))
         + 0.3 * np.cumsum(rng.standard_normal((3, N + 1, p)), axis=1) * np.sqrt(DT))
    x0 = rng.standard_normal((3, n))
    # independent well-posedness checks: stabilising CARE solution, modest rho(H) dt
    X = scipy.linalg.solve_continuous_are(A, B, D.T @ Q @ D, P)
    assert np.max(np.linalg.eigvals(A - B @ np.linalg.solve(P, B.T @ X)).real) < 0
    H = np.block([[A, -B @ np.linalg.solve(P, B.T)], [-D.T @ Q @ D, -A.T]])
    assert np.max(np.abs(np.linalg.eigvals(H))) * DT < 1.0
    return dict(A=A, B=B, D=D, Q=Q, P=P, S=S, r=r, x0=x0)


def solve(c, method, horizon, strategy, **kw):
    return lqt.solve(lqt.LinearSystem(c["A"], c["B"], c["D"]), lqt.Weights(c["Q"], c["P"], c["S"]),
                     c["r"], DT, c["x0"], method=method, horizon=horizon, strategy=strategy, **kw)


def cast(c, dtype):
    return {k: jnp.asarray(v, dtype) for k, v in c.items()}


def check_status(sols):
    for key, s in sols.items():
        assert np.all(np.asarray(s.status) == 0), (key, s.status)


PLANT = dict(seed=4, n=4, m=2, p=2)
F32_CASES = (("continuous", "finite"), ("discrete", "finite"), ("continuous", "infinite"))
# float64: the F32_CASES by default (one per code path of a strategy: the Riccati scan of each
# scheme, the constant-map passes), every (method, horizon) in the long profile (the one jit of
# all 19 solves compiled for about 40 s of the default suite's 5 minutes)
LONG = os.environ.get("LQTJAX_LONG") == "1"
CASES64 = tuple((m, h) for m in METHODS for h in HORIZONS) if LONG else F32_CASES


@pytest.fixture(scope="module")
def plant():
    return draw(PLANT["seed"], PLANT["n"], PLANT["m"], PLANT["p"])


@pytest.fixture(scope="module")
def sols64(plant):
    """float64: every (method, horizon, strategy), plus auto, in one compile."""

    @jax.jit
    def run(c):
        out = {f"{m}/{h}/{s}": solve(c, m, h, s)
               for m, h in CASES64 for s in ("sequential", *ALT)}
        out["continuous/finite/auto"] = solve(c, "continuous", "finite", "auto")
        return out

    sols = run(cast(plant, jnp.float64))
    check_status(sols)
    return sols


@pytest.fixture(scope="module")
def sols32(plant):
    """float32 inputs: F32_CASES with both strategies, in one compile."""

    @jax.jit
    def run(c):
        return {f"{m}/{h}/{s}": solve(c, m, h, s)
                for m, h in F32_CASES for s in ("sequential", *ALT)}

    sols = run(cast(plant, jnp.float32))
    check_status(sols)
    for key, s in sols.items():
        assert s.x.dtype == s.R.dtype == s.cost.dtype == jnp.float32, key
    return sols


@pytest.mark.parametrize("strategy", ALT)
@pytest.mark.parametrize(("method", "horizon"), [
    pytest.param(m, h, marks=() if (m, h) in F32_CASES else pytest.mark.long)
    for h in HORIZONS for m in METHODS])
def test_parallel_equals_sequential_float64(sols64, method, horizon, strategy):
    seq, par = sols64[f"{method}/{horizon}/sequential"], sols64[f"{method}/{horizon}/{strategy}"]
    errs = {f: rel(getattr(par, f), getattr(seq, f)) for f in FIELDS}
    assert max(errs.values()) <= TOL64, errs
    # the two really are different computations (not the same program twice)
    assert errs["x"] > 0 or errs["h"] > 0, errs


@pytest.mark.parametrize("strategy", ALT)
def test_parallel_equals_sequential_float32(sols32, sols64, strategy):
    table = []
    for m, h in F32_CASES:
        seq32, par32 = sols32[f"{m}/{h}/sequential"], sols32[f"{m}/{h}/{strategy}"]
        seq64 = sols64[f"{m}/{h}/sequential"]
        e32 = {f: rel(getattr(par32, f), getattr(seq32, f)) for f in FIELDS}
        e64 = {f: rel(getattr(par32, f), getattr(seq64, f)) for f in FIELDS}
        table.append((m, h, e32, e64))
    print(f"\nfloat32 {strategy}, max rel. error over x,u,h,R,G,cost: vs float32 sequential | vs "
          "float64 sequential")
    for m, h, e32, e64 in table:
        print(f"  {m:10s} {h:8s} {max(e32.values()):9.2e} | {max(e64.values()):9.2e}")
    for m, h, e32, e64 in table:
        assert max(e32.values()) <= TOL32, (m, h, e32)
        assert max(e64.values()) <= TOL32_VS64, (m, h, e64)


def test_auto_is_sequential_on_cpu(sols64):
    if jax.default_backend() != "cpu":
        pytest.skip("auto picks parallel off CPU")
    seq, auto = sols64["continuous/finite/sequential"], sols64["continuous/finite/auto"]
    for f in FIELDS:  # bitwise: the same program (parallel differs at ~1e-15, see above)
        np.testing.assert_array_equal(np.asarray(getattr(auto, f)), np.asarray(getattr(seq, f)),
                                      err_msg=f)


def test_unknown_strategy_raises(plant):
    c = plant
    with pytest.raises(ValueError, match="strategy"):
        solve(c, "continuous", "finite", "paralel")
    with pytest.raises(ValueError, match="strategy"):
        solve(c, "discrete", "finite", None)


# --- gradients ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def grads2():
    """Plant 2: value, gradient (q, P, r) and the primal solution, per strategy, one compile."""
    c = draw(2, 2, 1, 1)
    A, B, D, S, x0 = (jnp.asarray(c[k]) for k in ("A", "B", "D", "S", "x0"))

    def loss(q, P, r, strategy):
        sol = lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(q, P, S), r, DT, x0,
                        method="continuous", strategy=strategy)
        return jnp.sum(sol.cost), sol

    @jax.jit
    def run(q, P, r):
        return {s: jax.value_and_grad(loss, argnums=(0, 1, 2), has_aux=True)(q, P, r, s)
                for s in ("sequential", *ALT)}

    q0, P0, r0 = jnp.asarray(7.0), jnp.asarray(c["P"]), jnp.asarray(c["r"])
    return run, (q0, P0, r0)


@pytest.mark.parametrize("strategy", ALT)
def test_parallel_primal_equals_sequential_n2(grads2, strategy):
    run, args = grads2
    out = run(*args)
    (_, seq), _ = out["sequential"]
    (_, par), _ = out[strategy]
    check_status({"seq": seq, "par": par})
    errs = {f: rel(getattr(par, f), getattr(seq, f)) for f in FIELDS}
    assert max(errs.values()) <= TOL64, errs


@pytest.mark.parametrize("strategy", ALT)
def test_parallel_gradients_equal_sequential(grads2, strategy):
    run, args = grads2
    out = run(*args)
    (_, _), g_seq = out["sequential"]
    (_, _), g_par = out[strategy]
    for name, a, b in zip(("q", "P", "r"), g_par, g_seq, strict=True):
        assert np.all(np.isfinite(np.asarray(a))), name
        assert np.max(np.abs(np.asarray(b))) > 0, name
        print(f"\n  grad {name}: {strategy} vs sequential rel. diff {rel(a, b):.1e}", end="")
        assert rel(a, b) <= 1e-8, (name, rel(a, b))


def test_parallel_gradients_match_finite_differences(grads2):
    run, (q0, P0, r0) = grads2
    (_, _), g = run(q0, P0, r0)["parallel"]
    rng = np.random.default_rng(11)
    E = rng.standard_normal(P0.shape)
    dirs = {"q": (jnp.asarray(1.0), jnp.zeros_like(P0), jnp.zeros_like(r0)),
            "P": (jnp.asarray(0.0), jnp.asarray(E + E.T), jnp.zeros_like(r0)),
            "r": (jnp.asarray(0.0), jnp.zeros_like(P0), jnp.asarray(rng.standard_normal(r0.shape)))}
    scale = {"q": float(q0), "P": float(jnp.abs(P0).max()), "r": float(jnp.abs(r0).max())}
    for name, (dq, dP, dr) in dirs.items():
        eps = 1e-5 * scale[name] / float(max(jnp.abs(dq), jnp.abs(dP).max(), jnp.abs(dr).max()))

        def value(sign, dq=dq, dP=dP, dr=dr, eps=eps):
            (v, _), _ = run(q0 + sign * eps * dq, P0 + sign * eps * dP, r0 + sign * eps * dr)[
                "parallel"]
            return float(v)

        fd = (value(1.0) - value(-1.0)) / (2 * eps)
        ad = float(g[0] * dq + jnp.sum(g[1] * dP) + jnp.sum(g[2] * dr))
        print(f"\n  dJ/d{name}: grad (parallel) {ad:.12g}, central difference {fd:.12g}, "
              f"rel. diff {abs(ad - fd) / abs(fd):.1e}", end="")
        assert abs(ad - fd) <= 1e-6 * abs(fd), (name, ad, fd)


@pytest.mark.parametrize("n_steps", [1, 2, 3, 4, 15, 16, 17, 4000, 100_000])
def test_block_shape_covers_the_horizon(n_steps):
    from lqtjax.core.strategies import block_shape

    L, K = block_shape(n_steps)
    assert K * L >= n_steps > (K - 1) * L
    assert L == max(1, int(np.ceil(np.sqrt(n_steps))))


def test_module_horizon_pads_the_blocks():
    """N of this module exercises the padded steps of "blocked" and odd levels of "parallel"."""
    from lqtjax.core.strategies import block_shape

    L, K = block_shape(N)
    assert K * L > N and N & (N - 1) != 0
