"""Reference paths: how the solver's ``r (..., N+1, p)`` is made, and the result between samples.

:mod:`~lqtjax.paths.references` -- the paper's references (§5 lines and arcs, §6 saw-tooth),
waypoint paths and random families; :mod:`~lqtjax.paths.waypoints` -- timed waypoints to sampled
references on the host (NumPy); :mod:`~lqtjax.paths.trajectory` -- the continuous-time evaluator
of a solution (:class:`Trajectory`, cubic Hermite pieces).

May import: :mod:`lqtjax.core`. Nothing here reads or writes files.
"""
