"""The realistic scene under an attitude estimate whose roll and pitch wander as PX4 1.15
SIH's EKF did in docs/sitl.md's flights (ATTITUDE minus truth: roll std 0.77 deg, pitch
0.45 deg; here a first-order Gauss-Markov error, ``sensing.attitude_error_std_deg``,
correlation time 10 s), with the daemon's attitude tracking on (the default) and off:
the position's wander (std of x / y / z over 30-120 s), the error's p95 over the same
span, and the error at 60 / 120 s. PX4 SIH's flights wandered by x / y / z std
0.14 / 0.13 / 0.02 m; ArduCopter SITL's EKF (within 0.1 deg) did not. Then the same
with SIH's rate error (``sensing.rate_error_std_rad_s`` 0.011 / 0.005 / 0.003 rad/s,
correlation time 5 s: the rate the autopilot reports and flies by, off the truth; SIH's
std of 1 s means in docs/sitl.md), alone and with the tilt error.

    .venv/bin/python benchmarks/bench_tilt_error.py [--seeds 0,1] [--jobs 2]
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sim_bridge.scenes import Scene, parse_seeds, scenario_dict, seeds_jobs_parser
from sim_bridge.simulate import load_scenario, run

SIH_TILT_STD_DEG = (0.8, 0.5, 0.0)
TAU_S = 10.0
SIH_RATE_STD_RAD_S = (0.011, 0.005, 0.003)
RATE_TAU_S = 5.0


def one(job: tuple[bool, int, str]) -> str:
    tracking, seed, errors = job
    sc = scenario_dict(Scene("realistic"))
    if "tilt" in errors:
        sc["sensing"].update(attitude_error_std_deg=list(SIH_TILT_STD_DEG),
                             attitude_error_tau_s=TAU_S)
    if "rate" in errors:
        sc["sensing"].update(rate_error_std_rad_s=list(SIH_RATE_STD_RAD_S),
                             rate_error_tau_s=RATE_TAU_S)
    sc["simulation"]["seed"] = seed
    sc.setdefault("daemon", {})["attitude_tracking"] = tracking
    r = run(load_scenario(sc))
    d = r.p_W_m - r.xi_star_W_m
    m = r.t_s >= 30.0
    e = np.linalg.norm(d, axis=1)
    i60 = int(np.searchsorted(r.t_s, 60.0))
    sd = d[m].std(axis=0)
    return (f"SIH-like error {errors:9s}  tracking {'on ' if tracking else 'off'}  seed "
            f"{seed}:  x/y/z std {sd[0]:.3f} / {sd[1]:.3f} / {sd[2]:.3f} m,  "
            f"p95 {np.percentile(e[m], 95):.3f} m,  60 s {e[i60]:.3f} m,  "
            f"120 s {e[-1]:.3f} m,  failsafe {r.failsafe_monitor or 'none'}")


def main() -> None:
    a = seeds_jobs_parser(__doc__, "0,1", 2).parse_args()
    seeds = parse_seeds(a.seeds)
    jobs = [(tr, s, err) for err in ("none", "tilt", "rate", "tilt+rate")
            for tr in (True, False) for s in seeds]
    with ProcessPoolExecutor(a.jobs) as ex:
        for line in ex.map(one, jobs):
            print(line, flush=True)


if __name__ == "__main__":
    main()
