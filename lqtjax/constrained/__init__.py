"""Hard limits: constrained LQT for the discrete (zero-order-hold) method, solved by ADMM.

The problem is the exact ZOH tracking problem of ``method="discrete"`` (:class:`lqtjax.core.schemes.
Discrete`) with box limits on linear functions of the state and the input:

    min  1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k' Q e_k + u_k' P u_k),   e_k = r_k - D x_k
    s.t. x_{k+1} = Ad x_k + Bd u_k,  x_0 given,
         lower <= Cx x_k + Cu u_k <= upper         (k = 0..N-1, the stage limits),
         lower <= Cx x_N <= upper                  (k = N, the rows of the limits with Cu = 0),
         t_lower <= Ct x_N - target <= t_upper     (optional terminal rows, per path).

It is a convex QP. It is solved by the OSQP splitting (Stellato et al., Math. Prog. Comp. 2020)
``z = C w``, ``z`` in the box, with the dynamics kept exact inside the ``w`` step: each
iteration is an LQ tracking solve whose quadratic part (the state weight ``dt D'QD + ρ Cx'Cx``,
cross term ``ρ Cx'Cu``, input weight ``dt P + ρ Cu'Cu``) depends on ρ alone, and only the
linear terms (from the reference and from ``z - y/ρ``) change between iterations and paths:
each iteration is one reverse and one forward ``lax.scan`` of matrix-vector products.

Convergence (issue 19):

- **Adaptive ρ on a ladder.** ρ is per row, ``ρ_i = Settings.rho / (a_i' H^-1 a_i)``
  (diagonal equilibration of ``C H^-1 C'``), times a common factor from a ladder of
  ``rho_ladder`` rungs ``rho_step**j``. The ladder's Riccati factorisations (one reverse scan
  each) are computed once per solve and shared by every path and iteration; at each check a
  path moves to the rung nearest OSQP's update ``ρ sqrt((prim / scale) / (dual / scale))``
  when that is more than ``rho_tolerance`` away. A ladder rather than refactoring: the
  factorisation is shared by the batch, while a per-path refactor would store one per path
  (``B N (m n + m²)`` numbers) and, under ``vmap``, run on every check of every path.
- **Anderson acceleration** (type II, memory ``Settings.anderson``, safeguarded: a step whose
  fixed-point residual grows is replaced by the plain one) of the Douglas-Rachford variable
  ``ζ = z + y/ρ`` (:mod:`lqtjax.constrained.anderson`); its memory is dropped on a rung change.
- Over-relaxation ``alpha = 1.6``; the OSQP stopping rule on the primal residual (bound-scaled)
  and the dual residual (the reduced gradient in u, relative to its largest term), both
  ``1e-4``, which float32 reaches (its rounding is about ``1e-7`` of those scales).
- **Solution polishing** (OSQP's; :mod:`lqtjax.constrained.polish`). From iteration
  ``polish_start`` (50) and then every ``polish_every`` (50) iterations, each running path
  guesses its active set from the multipliers (``y > 0`` upper, ``y < 0`` lower), solves the
  equality-constrained LQ problem on it (a per-path time-varying Riccati pass, the active rows
  as penalties, the penalty's bias removed by multiplier refinement on the same factorisation),
  corrects the set by primal-dual active-set passes until it repeats (at most
  ``polish_passes``), and stops ``SOLVED`` with that solution only if it meets the same stopping
  rule (``ConstrainedSolution.polished``); otherwise the ADMM goes on unchanged. An attempt is a
  round of the loop, not a ``lax.cond`` per check (under ``vmap`` a cond runs both branches):
  its cost is a few Riccati passes of ``N`` steps per path, once per ``polish_every``
  iterations. On the families of ``experiments/limits_convergence.py`` measured (38: N = 100
  and, for 2 axes of the double integrator, 1000) the largest median fell from 385 to 100
  iterations and the largest 99th percentile from 2996 to 454 (float64) and from 4260 to 1476
  (float32); ~95 % of the paths stop polished. In float32, where the penalty is capped,
  polishing refines the multipliers at least ``iteration.CAPPED_REFINE`` = 20 times per
  factorisation (3 left active final rows 1e-3 off their bounds): the largest float32 99th
  percentile over the 12 families measured again fell from 1476 to 309
  (``experiments/README.md``). Each float32 polishing solve ends with one step of iterative
  refinement (``polish._correct``): float32's Riccati solves of a long horizon leave a gradient
  error above the dual tolerance (N = 2000: up to 17x) that the step removes. A warm start
  (nonzero multipliers) may make its first attempt early (``Settings.polish_warm``; off by
  default: it did not pay on a CPU).

**Per axis.** A problem that separates into axes (a chain of integrators per axis, diagonal
weights, each limit and terminal row on one axis) is solved as one ADMM per axis, the axes as
extra lanes of the batch, under the path's stopping test (``solve_constrained(decouple=)``,
:mod:`lqtjax.constrained.axes`).

The loop is a ``lax.while_loop`` stopped on the residuals (checked every ``check_every``
iterations), batched over references with ``vmap`` (each path keeps its own iteration count,
rung and status), warm-startable from a previous ``(z, y, rung)``. The limit rows are scaled by
their bounds, so the residuals and ``violation`` are relative to the bounds.

The ``w`` returned (``x``, ``u``) satisfies the dynamics exactly; the bounds hold to the primal
residual. **Feasible** has one definition (:func:`verdict`, used by :func:`solve_constrained`,
:func:`time_scale`, the torque limits and the CLI): the iteration converged, no bound is
violated by more than ``FEASIBLE_VIOLATION`` (relative) and, where a deviation bound is given,
the path keeps to it; ``reason`` names the part that failed ("not converged" is not
"infeasible"). A path whose QP has no solution (only possible with terminal rows, or an ``x0``
outside the limits) is detected by the OSQP primal infeasibility certificate
(``status == PRIMAL_INFEASIBLE``).

**Per segment.** :func:`segment_scale` gives each waypoint segment of a path its own factor
(the waypoints retimed, resampled on the fixed ``dt`` grid to a static horizon, at rest on the
last waypoint from the retimed end; :mod:`lqtjax.constrained.segments`), so a path is slowed
only where its limits bind.

Gradients: the ``while_loop`` solve is not reverse-differentiable. ``Settings(unrolled=True)``
runs the same iteration as a ``lax.scan`` of ``max_iter`` iterations (frozen per path once
converged), differentiable in forward and reverse mode by unrolling: the gradient is that of the
computed iterate, which tends to the derivative of the QP solution as the iterate converges
(tested against finite differences of the converged solution). The unrolled solve does not
polish (``Settings.polish`` is ignored there): a polished solution's derivative would be that of
a guessed active set, not of the iteration that is unrolled.
"""

from lqtjax.constrained.admm import row_curvatures, solve_constrained
from lqtjax.constrained.limits import arrival, derivative_limits
from lqtjax.constrained.problem import (
    DEFAULT_SETTINGS,
    DEVIATES,
    FEASIBLE,
    FEASIBLE_VIOLATION,
    INFEASIBLE,
    MAX_ITER,
    NON_FINITE,
    NOT_CONVERGED,
    NOT_FINITE,
    OUT_OF_BOUNDS,
    PRIMAL_INFEASIBLE,
    SOLVED,
    STATUS_NAMES,
    VERDICT_NAMES,
    ConstrainedSolution,
    Limits,
    Settings,
    Terminal,
    WarmStart,
    status_messages,
    verdict,
)
from lqtjax.constrained.segments import SegmentTiming, resample, retime, segment_scale
from lqtjax.constrained.timing import path_deviation, time_scale

__all__ = [
    "DEFAULT_SETTINGS", "DEVIATES", "FEASIBLE", "FEASIBLE_VIOLATION", "INFEASIBLE", "MAX_ITER",
    "NON_FINITE", "NOT_CONVERGED", "NOT_FINITE", "OUT_OF_BOUNDS", "PRIMAL_INFEASIBLE", "SOLVED",
    "STATUS_NAMES", "VERDICT_NAMES", "ConstrainedSolution", "Limits", "SegmentTiming", "Settings",
    "Terminal", "WarmStart", "arrival", "derivative_limits", "path_deviation", "resample",
    "retime", "row_curvatures", "segment_scale", "solve_constrained", "status_messages",
    "time_scale", "verdict",
]
