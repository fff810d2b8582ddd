"""Basin map speed: the paper's scenario on a 50 x 50 grid (2,500 initial conditions,
80 s simulated each), vectorised and spread over all cores. Target: <= 60 s.

    .venv/bin/python benchmarks/bench_basin.py [--grid 50]
"""

from __future__ import annotations

import argparse
import os

from sim_bridge.basin import basin_map, load_basin_config

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, default=50)
    a = ap.parse_args()
    path = os.path.join(REPO, "configs", "paper.yaml")
    res = basin_map(path, load_basin_config(path, a.grid))
    n = res.n_initial_conditions
    print(f"basin map: {n} initial conditions x 80 s simulated in {res.wall_time_s:.1f} s wall "
          f"({res.wall_time_s / n * 1e3:.1f} ms each) on {os.cpu_count()} cores; "
          f"target <= 60 s for >= 2500")


if __name__ == "__main__":
    main()
