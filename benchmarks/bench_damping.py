"""The nonlinear damping's noise bias (docs/derivation.md section 13): the 1 m square 8 m
in front of a forward camera (issue 11's far scene, the shipped realistic.yaml defaults,
monitors on), with the damping's M3 low-passed (``damping_filter_s`` 0.3 s, the
default) and with each step's own M3 (0, the paper), at the scene's camera noise
(1e-3 rad) and twice it. Per run: the depth (x) and height (z) errors' means over 60-120
s (a steady offset: camera noise through the law's nonlinear terms, O(noise^2)), the
lateral (y) std, and the error at 120 s. Rows "heading from the autopilot" take the
frame's yaw from the simulator's exact one, so that the heading filter's noise
(lateral, section 8) does not mix in; the last rows fly the default compass-free
heading.

    .venv/bin/python benchmarks/bench_damping.py [--seeds 0,1,2] [--jobs 2]
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sim_bridge.scenes import Scene, parse_seeds, scenario_dict, seeds_jobs_parser
from sim_bridge.simulate import load_scenario, run


def one(job: tuple[float, float, bool, int]
        ) -> tuple[tuple[float, float, bool, int], str, float]:
    """One run: its job, its table row and its depth offset (m)."""
    tau_s, noise_rad, ap_heading, seed = job
    sc = scenario_dict(Scene("far", distance_m=8.0, sensing={"feature_noise_rad": noise_rad}))
    sc["simulation"]["seed"] = seed
    ov: dict[str, object] = {"damping_filter_s": tau_s}
    if ap_heading:
        ov["heading.source"] = "autopilot"
    r = run(load_scenario(sc, ov))
    d = r.p_W_m - r.xi_star_W_m
    m = r.t_s >= 60.0
    mean, sd = d[m].mean(axis=0), d[m].std(axis=0)
    e120 = float(np.linalg.norm(d[-1]))
    return job, (f"| {'autopilot' if ap_heading else 'target'} | {noise_rad:g} | {tau_s:g} | "
                 f"{seed} | {mean[0]:+.4f} | {mean[2]:+.4f} | {sd[1]:.4f} | {e120:.4f} | "
                 f"{r.failsafe_monitor or 'none'} |"), float(mean[0])


def main() -> None:
    a = seeds_jobs_parser(__doc__, "0,1,2", 2).parse_args()
    seeds = parse_seeds(a.seeds)
    jobs = [(tau, noise, True, s) for noise in (1e-3, 2e-3) for tau in (0.0, 0.3)
            for s in seeds]
    jobs += [(tau, 1e-3, False, s) for tau in (0.0, 0.3) for s in seeds]
    print("| heading | bearing noise rad | damping_filter_s | seed | depth x mean 60-120 s m "
          "| height z mean m | lateral y std m | error at 120 s m | failsafe |")
    print("|---|---|---|---|---|---|---|---|---|")
    depth: dict[tuple[float, float, bool, int], float] = {}
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        for job, row, x_m in ex.map(one, jobs):
            depth[job] = x_m
            print(row, flush=True)
    print()
    for ap_h in (True, False):
        for noise in ((1e-3, 2e-3) if ap_h else (1e-3,)):
            for tau in (0.0, 0.3):
                xs = [round(depth[(tau, noise, ap_h, s)], 4) for s in seeds]
                print(f"heading {'autopilot' if ap_h else 'target'}, noise {noise:g}, "
                      f"damping_filter_s {tau:g}: depth offset mean over seeds "
                      f"{np.mean(xs):+.4f} m")


if __name__ == "__main__":
    main()
