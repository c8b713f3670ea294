"""Write a waypoint CSV for timing ``lqtjax generate`` end to end (issue 10's user case).

    python experiments/make_waypoints_csv.py --out results/waypoints_300.csv
    lqtjax generate --input results/waypoints_300.csv --dt 0.01 --plant double \
        --unit rad --out results/batch300

Default: 300 paths of a 6-joint arm, 10 waypoints each, uniform in [-1, 1] rad, time stamps
at random intervals of 0.3-0.8 s (paths of about 5 s), seeded.
"""

import argparse
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/waypoints_300.csv"))
    ap.add_argument("--paths", type=int, default=300)
    ap.add_argument("--axes", type=int, default=6)
    ap.add_argument("--waypoints", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as f:
        f.write(",".join(["path_id", "t", *[f"q{j}" for j in range(args.axes)]]) + "\n")
        for b in range(args.paths):
            t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.3, 0.8, args.waypoints - 1))])
            q = rng.uniform(-1.0, 1.0, (args.waypoints, args.axes))
            for k in range(args.waypoints):
                f.write(",".join([f"path{b:03d}", f"{t[k]:.3f}", *(f"{v:.4f}" for v in q[k])])
                        + "\n")
    print(args.out)


if __name__ == "__main__":
    main()
