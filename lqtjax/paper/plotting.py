"""Figures in the style of the paper (the only module that imports matplotlib).

matplotlib is imported inside the functions, so ``import lqtjax`` stays light; figures are drawn
on the Agg canvas (no pyplot, no global state) and written atomically: to a temporary file in
the target directory, then ``os.replace``. Every function returns the path it wrote.

* :func:`plot_xy` -- xy curves (Fig. 1: the reference; Fig. 2: the response).
* :func:`plot_controls` -- control variables over time (Fig. 3).
* :func:`plot_joint_tracking` -- one joint's reference, response and error (Figs 4-7).
* :func:`plot_xy_paths` -- a batch of xy paths, e.g. a preview of random references.
* :func:`plot_path_preview` -- one path: position, velocity, acceleration and control.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from jax.typing import ArrayLike

from lqtjax.files.atomic import umask

_STYLES = ("-", "--", "-.", ":")


def figure(nrows: int = 1, figsize=(6.0, 4.5), sharex: bool = True):
    """A matplotlib ``Figure`` (Agg, no pyplot) with ``nrows`` stacked axes: ``(fig, axes)``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, axes


def save(fig, path) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically, with the mode of an ordinary file under the
    process umask (0644 under 022); return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, format="png", dpi=120)
        os.chmod(tmp, 0o666 & ~umask())  # as an ordinary file would be (mkstemp makes 0600)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _xy(a: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(a, float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N+1, 2) (an xy path), got {a.shape}")
    return a


def plot_xy(curves: Mapping[str, ArrayLike], path, *, title: str | None = None,
            marks: Mapping[str, ArrayLike] | None = None, units: str = "m") -> Path:
    """xy-plot of one or more paths (Fig. 1: reference; Fig. 2: position in the experiment).

    Args:
        curves: label -> ``(N+1, 2)`` path; drawn in order with distinct line styles.
        path: PNG file to write.
        title: figure title.
        marks: label -> ``(K, 2)`` points to mark (e.g. the corners).
        units: axis unit label.

    Returns:
        ``Path`` of the PNG.
    """
    fig, (ax,) = figure(figsize=(5.5, 5.0))
    for i, (label, c) in enumerate(curves.items()):
        c = _xy(c, f"curves[{label!r}]")
        ax.plot(c[:, 0], c[:, 1], _STYLES[i % len(_STYLES)], lw=1.5, label=label)
    for label, pts in (marks or {}).items():
        pts = np.atleast_2d(np.asarray(pts, float))
        ax.plot(pts[:, 0], pts[:, 1], "o", ms=4, mfc="none", label=label)
    ax.set_xlabel(f"x [{units}]")
    ax.set_ylabel(f"y [{units}]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if len(curves) + len(marks or {}) > 1:
        ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return save(fig, path)


def plot_controls(t: ArrayLike, u: ArrayLike, path, *, labels: Sequence[str] | None = None,
                  events: Sequence[float] = (), title: str | None = None,
                  ylabel: str = "u [m/s²]") -> Path:
    """Control variables over time (Fig. 3), with vertical lines at the reference's events.

    Args:
        t: ``(N+1,)`` [s]; u: ``(N+1, m)`` controls.
        path: PNG file to write.
        labels: one per control (default ``u1, u2, ...``).
        events: times to mark (e.g. the corner at 1.0 s).
        title, ylabel: text.

    Returns:
        ``Path`` of the PNG.
    """
    t, u = np.asarray(t, float), np.asarray(u, float).reshape(len(t), -1)
    labels = labels or [f"u{i + 1}" for i in range(u.shape[1])]
    fig, (ax,) = figure(figsize=(6.5, 4.0))
    for i in range(u.shape[1]):
        ax.plot(t, u[:, i], _STYLES[i % len(_STYLES)], lw=1.3, label=labels[i])
    for ev in events:
        ax.axvline(ev, color="0.6", lw=0.8, ls=":")
    ax.axhline(0.0, color="0.3", lw=0.5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return save(fig, path)


def plot_joint_tracking(t: ArrayLike, reference: ArrayLike, response: ArrayLike, path, *,
                        error: ArrayLike | None = None, title: str | None = None,
                        corners: Sequence[float] = (), units: str = "rad",
                        window: tuple[float, float] | None = None) -> Path:
    """One joint tracking a reference (Figs 4-7): reference and response above, error below.

    Args:
        t: ``(N+1,)`` [s]; reference, response: ``(N+1,)`` or ``(N+1, 1)``.
        path: PNG file to write.
        error: ``r - y`` (default computed from the two).
        title: figure title; corners: times to mark.
        units: unit of the joint coordinate; window: ``(t0, t1)`` to show (default all).

    Returns:
        ``Path`` of the PNG.
    """
    t = np.asarray(t, float)
    r, y = (np.asarray(a, float).reshape(len(t), -1)[:, 0] for a in (reference, response))
    e = r - y if error is None else np.asarray(error, float).reshape(len(t), -1)[:, 0]
    m = np.ones(t.shape, bool) if window is None else (t >= window[0]) & (t <= window[1])
    fig, (a0, a1) = figure(2, figsize=(6.5, 5.5))
    a0.plot(t[m], r[m], "--", lw=1.2, label="reference r")
    a0.plot(t[m], y[m], "-", lw=1.4, label="response q")
    a0.set_ylabel(f"q [{units}]")
    a0.legend(loc="best", fontsize=8)
    a1.plot(t[m], e[m], "-", lw=1.2, color="C3")
    a1.axhline(0.0, color="0.3", lw=0.5)
    a1.set_ylabel(f"e = r - q [{units}]")
    a1.set_xlabel("t [s]")
    for ax in (a0, a1):
        ax.grid(True, alpha=0.3)
        for c in corners:
            if window is None or window[0] <= c <= window[1]:
                ax.axvline(c, color="0.6", lw=0.8, ls=":")
    if title:
        a0.set_title(title)
    return save(fig, path)


def plot_xy_paths(paths: ArrayLike, references: ArrayLike | None = None, path=None, *,
                  title: str | None = None, max_paths: int = 16) -> Path:
    """A batch of xy paths in one plot (a preview of references or responses).

    Args:
        paths: ``(B, N+1, 2)`` (or one ``(N+1, 2)``) paths, solid lines.
        references: optional ``(B, N+1, 2)`` references, dashed in the same colours.
        path: PNG file to write (required).
        title: figure title; max_paths: draw at most this many.

    Returns:
        ``Path`` of the PNG.
    """
    if path is None:
        raise ValueError("plot_xy_paths needs path= (the PNG file to write)")
    P = np.asarray(paths, float)
    P = P[None] if P.ndim == 2 else P
    if P.ndim != 3 or P.shape[-1] != 2:
        raise ValueError(f"paths must have shape (B, N+1, 2), got {np.shape(paths)}")
    R = None if references is None else np.asarray(references, float).reshape(-1, *P.shape[1:])
    if R is not None and R.shape[0] != P.shape[0]:
        raise ValueError(f"references must match paths {P.shape}, got {np.shape(references)}")
    fig, (ax,) = figure(figsize=(5.5, 5.0))
    for b in range(min(P.shape[0], max_paths)):
        color = f"C{b % 10}"
        ax.plot(P[b, :, 0], P[b, :, 1], "-", lw=1.3, color=color)
        if R is not None:
            ax.plot(R[b, :, 0], R[b, :, 1], "--", lw=0.8, color=color, alpha=0.7)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    return save(fig, path)


def plot_path_preview(t: ArrayLike, position: ArrayLike, velocity: ArrayLike,
                      acceleration: ArrayLike, control: ArrayLike, path, *,
                      reference: ArrayLike | None = None, axes: Sequence[str] | None = None,
                      inputs: Sequence[str] | None = None, units: Mapping[str, str] | None = None,
                      title: str | None = None, max_lines: int = 8) -> Path:
    """One path: position (and its reference, dashed), velocity, acceleration and control.

    Each line carries a start marker (circle) and an end marker (square); the panels are
    labelled with their units.

    Args:
        t: ``(K,)`` [s]. position, velocity, acceleration: ``(K, p)``. control: ``(K, m)``.
        path: PNG file. reference: ``(K, p)``. axes, inputs: names of the ``p`` outputs and
            ``m`` inputs. units: ``{"position": ..., "velocity": ..., "acceleration": ...,
            <input name>: ...}``. max_lines: draw at most this many axes (and inputs).

    Returns:
        ``Path`` of the PNG.
    """
    t = np.asarray(t, float)
    panels = [np.asarray(a, float) for a in (position, velocity, acceleration, control)]
    for name, a in zip(("position", "velocity", "acceleration", "control"), panels, strict=True):
        if a.ndim != 2 or a.shape[0] != t.shape[0]:
            raise ValueError(f"{name} must have shape ({t.shape[0]}, k) (one row per time), got "
                             f"{a.shape}")
    units = dict(units or {})
    p, m = panels[0].shape[1], panels[3].shape[1]
    axes = list(axes) if axes is not None else [f"q{i}" for i in range(p)]
    inputs = list(inputs) if inputs is not None else [f"u{i}" for i in range(m)]
    control_unit = units.get(inputs[0], "") if inputs else ""
    labels = [f"position [{units.get('position', '-')}]",
              f"velocity [{units.get('velocity', '-')}]",
              f"acceleration [{units.get('acceleration', '-')}]",
              f"control [{control_unit or '-'}]"]
    fig, ax_list = figure(nrows=4, figsize=(7.0, 8.0))
    for i, (ax, a, label) in enumerate(zip(ax_list, panels, labels, strict=True)):
        names = inputs if i == 3 else axes
        for j in range(min(a.shape[1], max_lines)):
            color = f"C{j % 10}"
            ax.plot(t, a[:, j], "-", lw=1.2, color=color, label=names[j])
            ax.plot(t[0], a[0, j], "o", ms=5, color=color)
            ax.plot(t[-1], a[-1, j], "s", ms=5, color=color)
            if i == 0 and reference is not None:
                ax.plot(t, np.asarray(reference, float)[:, j], "--", lw=0.8, color=color,
                        alpha=0.7)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    ax_list[0].legend(loc="best", fontsize="small", ncol=min(p, 4))
    ax_list[3].legend(loc="best", fontsize="small", ncol=min(m, 4))
    ax_list[-1].set_xlabel("t [s]  (o start, ■ end; dashed: reference)")
    if title:
        ax_list[0].set_title(title)
    return save(fig, path)
