"""Campaign throughput against the process-pool basin it replaced (issue 15).

The same grid of the paper's scene (50 x 50 starts, 80 s each, the ``ideal_batch``
runner's chunks of 320) flown two ways on this machine, alternately:

- **pool**: what ``sim-bridge basin`` did before the campaign, a
  ``concurrent.futures.ProcessPoolExecutor`` mapping ``run_batch`` over the chunks;
- **campaign**: ``run_campaign`` of the basin's SPEC on a new ``LocalCluster`` (its
  start, the Parquet parts and the final table included).

Bound, from the issue: campaign cases/s >= 0.9 x the pool's (medians). Also printed:
the campaign's overhead per case (worker-seconds not spent in the cases, the cluster's
start included), and whether both give the same final errors (they must, bit for bit).

    .venv/bin/python benchmarks/bench_campaign.py [--grid 50] [--reps 3] [--workers N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from companion.configtools import load_yaml
from sim_bridge.basin import basin_spec, load_basin_config
from sim_bridge.campaign import run_campaign
from sim_bridge.campaign_runners import run_batch
from sim_bridge.campaign_store import read_cases
from sim_bridge.simulate import load_scenario

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BOUND = 0.9


def _chunk(args: tuple) -> np.ndarray:
    sc, xi0, duration_s, rate_hz = args
    return run_batch(sc, xi0, duration_s, rate_hz).final_error_m


def pool_run(spec, workers: int) -> tuple[float, np.ndarray]:
    """The old basin's pool over the same chunks (its tasks: the campaign's)."""
    t0 = time.perf_counter()
    sc = load_scenario(spec.scenario_raw(spec.cases()[0]))
    jobs = []
    for t in spec.tasks():
        xi0 = np.array([spec.scenario_raw(c)["initial"]["p_W_m"] for c in t.cases])
        jobs.append((sc, xi0, sc.simulation.duration_s, spec.ideal.rate_hz))
    with ProcessPoolExecutor(max_workers=workers) as ex:
        err = np.concatenate(list(ex.map(_chunk, jobs)))
    return time.perf_counter() - t0, err


def campaign_run(spec, workers: int) -> tuple[float, np.ndarray, float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        res = run_campaign(spec, tmp, workers=workers, progress=False, plots=False)
        err = np.array(read_cases(tmp).column("final_position_error_m").to_pylist())
    return res.wall_time_s, err, res.overhead_per_case_s, res.cluster_start_s


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", type=int, default=50)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = ap.parse_args()
    path = os.path.join(REPO, "configs", "paper.yaml")
    spec = basin_spec(load_yaml(path), load_basin_config(path, a.grid), path)
    n = spec.n_cases
    pool_s, camp_s, over, start = [], [], [], []
    same = True
    for r in range(a.reps):
        tp, ep = pool_run(spec, a.workers)
        tc, ec, oc, sc = campaign_run(spec, a.workers)
        same &= bool(np.array_equal(ep, ec))
        pool_s.append(tp)
        camp_s.append(tc)
        over.append(oc)
        start.append(sc)
        print(f"rep {r + 1}: pool {tp:.1f} s, campaign {tc:.1f} s (cluster start {sc:.2f} s)",
              flush=True)
    mp, mc = statistics.median(pool_s), statistics.median(camp_s)
    ratio = mp / mc
    print(f"grid {a.grid} x {a.grid} = {n} cases x {spec.fixed[0][1]:g} s, {len(spec.tasks())}"
          f" tasks, {a.workers} workers, {a.reps} alternating reps (medians):")
    print(f"  process pool: {mp:.1f} s = {n / mp:.1f} cases/s")
    print(f"  campaign:     {mc:.1f} s = {n / mc:.1f} cases/s (LocalCluster start "
          f"{statistics.median(start):.2f} s; overhead {statistics.median(over) * 1e3:.1f} "
          f"worker-ms per case)")
    print(f"  ratio campaign / pool: {ratio:.2f} (bound >= {BOUND}): "
          f"{'PASS' if ratio >= BOUND else 'FAIL'}; final errors bit-identical: {same}")


if __name__ == "__main__":
    main()
