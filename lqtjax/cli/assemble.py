"""The one-piece outputs of ``lqtjax generate``: ``trajectories.npz``, ``preview.png`` and
``overview.png``, written the same way from a solve in one piece and from the chunks of a
chunked run joined again (:func:`lqtjax.batch.load_results`), so that both leave the same files
with the same keys, shapes and dtypes.

A chunked run joins its chunks only when the joined arrays fit in ``--max-memory``
(:func:`joined_bytes`); otherwise its summary says so and the results stay in ``chunks/``.
"""

from __future__ import annotations

import json
import math

import numpy as np

SHARED = ("t", "G")  # not per reference: no batch axis
PREVIEW_REFERENCES = 4
PREVIEW_AXES = 8


def plot_overview(t, y, reference, path, *, title: str) -> str:
    """The first few responses (solid) and references (dashed); returns what was drawn.

    ``p == 2``: the xy paths (:func:`lqtjax.paper.plotting.plot_xy_paths`); any other ``p``: each
    axis (the first ``PREVIEW_AXES``) against time, one panel per axis.
    """
    from lqtjax.paper import plotting

    p = np.shape(y)[-1]
    y = np.asarray(y).reshape(-1, *np.shape(y)[-2:])[:PREVIEW_REFERENCES]
    ref = np.asarray(reference).reshape(-1, *np.shape(reference)[-2:])[:PREVIEW_REFERENCES]
    if p == 2:
        plotting.plot_xy_paths(y, references=ref, path=path, title=title)
        return "xy paths"
    rows = min(p, PREVIEW_AXES)
    fig, axes = plotting.figure(nrows=rows, figsize=(6.5, 1.0 + 1.4 * rows))
    t = np.asarray(t)
    for i, ax in enumerate(axes):
        for b in range(y.shape[0]):
            ax.plot(t, y[b, :, i], "-", lw=1.3, color=f"C{b}")
            ax.plot(t, ref[b, :, i], "--", lw=0.8, color=f"C{b}", alpha=0.7)
        ax.set_ylabel(f"axis {i}")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    plotting.save(fig, path)
    return f"each axis against time ({rows} of {p} axes)"


def plot_preview(point, t, reference, path, *, names: dict, units: dict, title: str) -> str:
    """The first path: position, velocity, acceleration and control against time
    (:func:`lqtjax.paper.plotting.plot_path_preview`); returns what was drawn."""
    from lqtjax.paper import plotting

    plotting.plot_path_preview(t, point.position, point.velocity, point.acceleration, point.u,
                               path, reference=reference, axes=names["axes"],
                               inputs=names["inputs"], units=units, title=title)
    return "position, velocity, acceleration and control of the first path"


def time_grid(dt: float, samples: int) -> np.ndarray:
    """``(samples,)`` float64 sample times [s], whatever the solve's dtype."""
    return dt * np.arange(samples, dtype=np.float64)


def joined_bytes(manifest) -> int:
    """Bytes of the arrays of a finished chunked run, joined
    (``manifest.outputs``: ``{name: (shape, dtype)}``, per reference but the shared ones)."""
    total = 0
    for name, (shape, dtype) in manifest.outputs.items():
        rows = 1 if name in manifest.shared else manifest.batch
        total += rows * math.prod(shape) * np.dtype(dtype).itemsize
    return total


def first_paths(arrays: dict, plant, method: str, count: int):
    """The solution of the first ``count`` paths at their samples
    (:func:`lqtjax.paths.trajectory.at_samples`), from the arrays of a solve (``t`` in the
    solve's dtype, as the solve's own grid)."""
    from lqtjax.paths import trajectory as interpolate

    return interpolate.at_samples(interpolate.Trajectory(
        arrays["t"].astype(arrays["x"].dtype), arrays["x"][:count], arrays["u"][:count],
        arrays["du"][:count], np.asarray(method == "discrete"), plant.system))


def save_trajectories(f, arrays: dict, batch, plant, weights: dict, args, meta: dict) -> None:
    """``trajectories.npz`` into the open file ``f``: the per-reference arrays (flat ``(B, ...)``
    in ``arrays``) shaped ``(*batch, ...)``, ``t`` and ``G`` as they are, the plant matrices
    ``A``, ``B``, ``D``, the weights, ``dt``, ``method``, ``horizon`` and the metadata (JSON)."""
    shaped = {k: (v if k in SHARED else v.reshape((*batch, *v.shape[1:])))
              for k, v in arrays.items()}
    np.savez(f, **shaped, A=np.asarray(plant.system.A), B=np.asarray(plant.system.B),
             D=np.asarray(plant.system.D), q=weights["q"], p=weights["p"], s=weights["s"],
             dt=meta["dt"], method=args.method, horizon=args.horizon,
             metadata=json.dumps(meta))


def save_plots(files, arrays: dict, point, names: dict, plant, path_ids) -> str:
    """Stage ``preview.png`` (the first path, without its padding) and ``overview.png`` (the
    first few paths) in ``files``; returns what the preview shows. ``point``: the first paths
    at their samples (:func:`first_paths`)."""
    end = int(arrays["length"][0])
    first = type(point)(*(a[0, :end] for a in point))
    preview = plot_preview(first, arrays["t"][:end], arrays["reference"][0, :end],
                           files.stage("preview.png"), names=names, units=plant.units,
                           title=f"LQT, {plant.name} plant: path {path_ids[0]}")
    plot_overview(arrays["t"], arrays["y"][:PREVIEW_REFERENCES],
                  arrays["reference"][:PREVIEW_REFERENCES], files.stage("overview.png"),
                  title="LQT (solid) and references (dashed)")
    return preview
