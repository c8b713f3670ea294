"""Files: every format lqtjax reads or writes, and the atomic writes behind them.

:mod:`~lqtjax.files.formats` -- waypoint tables (CSV, JSON, NPZ) in, per-path and ROS tables
out, plant matrices; :mod:`~lqtjax.files.atomic` -- all-or-nothing output folders, atomic single
files, and the SIGINT/SIGTERM handling that removes temporaries. ``data/`` holds the built-in
example waypoints.

May import: :mod:`lqtjax.paths` (waypoint timing) and below; never the CLI.
"""
