"""The scene table of issue 11 (parts 2 and 4) with the shipped defaults of
configs/realistic.yaml, monitors on: error at 10 / 30 / 60 / 120 s, failsafe, and PASS /
FAIL against the issue's bounds (sim_bridge/scenes.py: BOUND_60_M, BOUND_120_M, written
before measuring). Progress on stderr, the table on stdout.

    nice -n 10 .venv/bin/python benchmarks/bench_scenes.py --jobs 2 > docs/figures/bench_scenes.txt
"""

from __future__ import annotations

import sys

from sim_bridge.scenes import bench_main

if __name__ == "__main__":
    sys.exit(bench_main())
