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
cross term ``ρ Cx'Cu``, input weight ``dt P + ρ Cu'Cu``) never changes, so one Riccati
factorisation (a reverse ``lax.scan``) serves every iteration and every path; only the linear
terms (from the reference and from ``z - y/ρ``) change, and each iteration is one reverse and
one forward ``lax.scan`` of matrix-vector products. The loop is a ``lax.while_loop`` stopped on
the OSQP primal and dual residuals (checked every ``check_every`` iterations), batched over
references with ``vmap`` (each path keeps its own iteration count and status), warm-startable
from a previous ``(z, y)``. The limit rows are scaled by their bounds, so the residuals and
``violation`` are relative to the bounds.

The ``w`` returned (``x``, ``u``) satisfies the dynamics exactly; the bounds hold to the primal
residual. ``feasible`` is True where the iteration converged and no bound is violated by more
than ``FEASIBLE_VIOLATION`` (relative). A path whose QP has no solution (only possible with
terminal rows, or an ``x0`` outside the limits) is detected by the OSQP primal infeasibility
certificate (``status == PRIMAL_INFEASIBLE``).

Gradients: the ``while_loop`` solve is not reverse-differentiable. ``Settings(unrolled=True)``
runs the same iteration as a ``lax.scan`` of ``max_iter`` iterations (frozen per path once
converged), differentiable in forward and reverse mode by unrolling: the gradient is that of the
computed iterate, which tends to the derivative of the QP solution as the iterate converges
(tested against finite differences of the converged solution).
"""

from lqtjax.constrained.admm import row_curvatures, solve_constrained
from lqtjax.constrained.limits import arrival, derivative_limits
from lqtjax.constrained.problem import (
    DEFAULT_SETTINGS,
    FEASIBLE_VIOLATION,
    MAX_ITER,
    NON_FINITE,
    PRIMAL_INFEASIBLE,
    SOLVED,
    STATUS_NAMES,
    ConstrainedSolution,
    Limits,
    Settings,
    Terminal,
    WarmStart,
    status_messages,
)
from lqtjax.constrained.timing import path_deviation, time_scale

__all__ = [
    "DEFAULT_SETTINGS", "FEASIBLE_VIOLATION", "MAX_ITER", "NON_FINITE", "PRIMAL_INFEASIBLE",
    "SOLVED", "STATUS_NAMES", "ConstrainedSolution", "Limits", "Settings", "Terminal",
    "WarmStart", "arrival", "derivative_limits", "path_deviation", "row_curvatures",
    "solve_constrained", "status_messages", "time_scale",
]
