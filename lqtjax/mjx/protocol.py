"""The MJX plant protocol: what :func:`lqtjax.mjx.rollout.rollout` needs from a plant kind.

:class:`MJXPlant` (``io_shape``, ``initial_state``, ``evaluate``, ``integrate``), the state a
rollout carries (:class:`PlantState`), its result (:class:`Rollout`), the sampled affine
controller (:class:`AffineController`), and the one import of ``mujoco.mjx``. The plant kinds
are in :mod:`lqtjax.mjx.plants`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from functools import partial
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


def _import_mjx():
    """Import ``mujoco.mjx`` without its two "Failed to import warp" prints (CPU/GPU JAX path)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx
    for line in buf.getvalue().splitlines():
        if "import warp" not in line and "import mujoco_warp" not in line:
            print(line)
    return mjx


mjx = _import_mjx()


def _pytree(data, meta):
    return partial(jax.tree_util.register_dataclass, data_fields=data, meta_fields=meta)


# --------------------------------------------------------------------------------- containers
@_pytree(["gains", "feedforward"], ["period"])
@dataclasses.dataclass(frozen=True)
class AffineController:
    """Sampled affine state feedback ``u = gains[k] @ y + feedforward[k]``, held for ``period`` s.

    ``k`` is the controller sample index (sample ``k`` at ``t = k * period``); ``y`` the measured
    state of the plant (``plant.io_shape().measured``). ``period`` is static (in the treedef): a
    batch of controllers vmaps with ``in_axes=0``, shared gains with
    ``in_axes=AffineController(None, 0, period)``.

    Attributes:
        gains: ``(Nc+1, m, n_meas)`` feedback gains ``G_k``.
        feedforward: ``(Nc+1, m)`` feedforward ``f_k``.
        period: sample period in s; an integer multiple of the plant's ``dt``.
    """

    gains: Array
    feedforward: Array
    period: float

    @classmethod
    def from_trajectory(cls, gains: ArrayLike, x: ArrayLike, u: ArrayLike, period: float):
        """From an optimal trajectory, ``f_k = u_k - G_k x_k``: gains ``(N+1, m, n)``, ``x``
        ``(..., N+1, n)``, ``u`` ``(..., N+1, m)``, e.g. ``sol.G, sol.x, sol.u`` of ``solve``
        sampled every ``period`` (feedforward ``(..., N+1, m)``; gains are not broadcast)."""
        gains, x, u = jnp.asarray(gains), jnp.asarray(x), jnp.asarray(u)
        return cls(gains, u - jnp.einsum("kmn,...kn->...km", gains, x), float(period))


class IOShape(NamedTuple):
    """What a plant's controller sees: ``m`` outputs, the ``n_meas`` measured state ``measured``."""

    m: int
    n_meas: int
    measured: str


class PlantState(NamedTuple):
    """The state a rollout carries: joints ``q, qd`` ``(nv,)`` and the plant kind's own actuator
    state ``actuator`` ``(k,)`` (the load pressures of a hydraulic arm; ``(0,)`` if none)."""

    q: Array
    qd: Array
    actuator: Array


class Rollout(NamedTuple):
    """A simulated trajectory on the plant grid ``t = dt * arange(Nsteps + 1)``.

    Attributes:
        t: ``(Nsteps+1,)`` times in s.
        q, qd: ``(Nsteps+1, nv)`` joint positions and velocities.
        p, pd: ``(Nsteps+1, 3)`` world position and velocity of the plant's site (None without).
        u: ``(Nsteps+1, m)`` held controller output (transformed control, or valve command).
        tau: ``(Nsteps+1, nv)`` applied joint torques.
        actuator: ``(Nsteps+1, k)`` the plant's actuator state (``k = 0`` for computed torque).
    """

    t: Array
    q: Array
    qd: Array
    p: Array | None
    pd: Array | None
    u: Array
    tau: Array
    actuator: Array

    @property
    def pressure(self) -> Array | None:
        """The load pressures ``(Nsteps+1, nv)`` of a hydraulic arm (None without actuator
        state)."""
        return self.actuator if self.actuator.shape[-1] else None


@runtime_checkable
class MJXPlant(Protocol):
    """What :func:`rollout` needs from a plant kind (a frozen dataclass registered as a pytree).

    Attributes: ``model``/``data`` (``mjx.Model``/``mjx.Data``), ``dt`` (step in s), ``site``
    (end-effector site id, -1 for none), ``constrained`` (contacts or limits: no reverse mode).
    """

    model: mjx.Model
    data: mjx.Data
    dt: float
    site: int
    constrained: bool

    def io_shape(self) -> IOShape:
        """Controller outputs and measured state."""

    def initial_state(self, q0: Array, qd0: Array, actuator0: ArrayLike | None) -> PlantState:
        """The rollout's initial :class:`PlantState` (default actuator state when None)."""

    def evaluate(self, state: PlantState, gain: Array, feedforward: Array, u_held: Array,
                 sample: Array) -> tuple[tuple, Array, Array]:
        """One MJX evaluation: ``(Rollout row without t, qacc (nv,), u (m,))``; ``u`` is the new
        command ``gain @ y + feedforward`` where ``sample`` is True, else ``u_held``."""

    def integrate(self, state: PlantState, qacc: Array, u: Array) -> PlantState:
        """The state one step ``dt`` later."""
