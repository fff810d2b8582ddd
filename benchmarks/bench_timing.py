"""Frames used at their capture time (docs/derivation.md section 9): the realistic
scenario (`configs/realistic.yaml`) and the same on a busy board (`configs/jitter.yaml`:
30 ms + U(0, 200 ms) latency, 10 % of the frames lost), 120 s through the daemon's tick,
with the prediction over the frame's age (the shipped `frame_prediction_max_s: 0.5`) and
without it (`0`: the paper's step, the code before). Prints per run the error at 60 and
120 s, the largest thrust-setpoint rate after the first 5 s (the approach), its rms, and
the range of the adaptive estimate a^ (true a = 0.2), then the means.

    .venv/bin/python benchmarks/bench_timing.py [--seeds 0,1,2] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from sim_bridge.simulate import load_scenario, run

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def one(job: tuple[str, int, float]) -> tuple[str, int, float, dict[str, float]]:
    cfg, seed, pmax = job
    sc = load_scenario(os.path.join(REPO, "configs", cfg), {"frame_prediction_max_s": pmax})
    r = run(replace(sc, simulation=replace(sc.simulation, seed=seed)))
    t, err = r.t_s, np.linalg.norm(r.p_W_m - r.xi_star_W_m, axis=1)
    rate = np.diff(r.thrust_sp_N) / np.diff(t)
    late = t[1:] > 5.0
    return cfg, seed, pmax, {
        "err60_m": float(err[np.searchsorted(t, 60.0) - 1]), "err120_m": float(err[-1]),
        "t_end_s": float(t[-1]), "max_dTdt_N_s": float(np.max(np.abs(rate[late]))),
        "rms_dTdt_N_s": float(np.sqrt(np.mean(rate[late] ** 2))),
        "a_min": float(r.a_hat.min()), "a_max": float(r.a_hat.max()),
        "failsafe": 0.0 if r.failsafe_cause is None else 1.0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    jobs = [(c, s, p) for c in ("realistic.yaml", "jitter.yaml") for s in seeds
            for p in (0.0, 0.5)]
    with ProcessPoolExecutor(a.workers) as ex:
        res = list(ex.map(one, jobs))
    print(f"{'config':15s} seed pred  err60   err120  max|dT/dt| rms|dT/dt|  a^ range"
          "         failsafe")
    for cfg, seed, p, m in res:
        print(f"{cfg:15s} {seed:4d} {'on ' if p else 'off'}  {m['err60_m']:.4f}  "
              f"{m['err120_m']:.4f}  {m['max_dTdt_N_s']:7.2f}    {m['rms_dTdt_N_s']:6.3f}"
              f"     [{m['a_min']:.4f}, {m['a_max']:.4f}]  {int(m['failsafe'])}")
    for cfg in ("realistic.yaml", "jitter.yaml"):
        for p in (0.0, 0.5):
            ms = [m for c, _, q, m in res if c == cfg and q == p]
            mean = {k: float(np.mean([m[k] for m in ms])) for k in ms[0]}
            print(f"mean {cfg:15s} prediction {'on ' if p else 'off'}: err120 "
                  f"{mean['err120_m']:.4f} m (max {max(m['err120_m'] for m in ms):.4f}), "
                  f"max|dT/dt| {mean['max_dTdt_N_s']:.2f} N/s, a^ range "
                  f"[{min(m['a_min'] for m in ms):.4f}, {max(m['a_max'] for m in ms):.4f}]")


if __name__ == "__main__":
    main()
