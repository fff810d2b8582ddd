"""Figures of the compass-free heading (docs/derivation.md section 8).

1. The image fix's per-frame precision (std over 400 frames, 1e-3 rad bearing noise) on
   forward and downward scenes, next to the Cramer-Rao bound, and its time per call.
2. ``--closed-loop``: the realistic scene (configs/realistic.yaml: forward camera, 1 m
   square, set point 3 m away) flown by the daemon's tick with the plant
   (tests/lawrun_loop.py), the autopilot's yaw 0 / 5 / 15 deg off, with the heading from
   the target and from the autopilot: the error at 10 / 30 / 60 / 120 s.

    .venv/bin/python benchmarks/bench_heading.py [--closed-loop] [--duration S]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from companion.ibvs.heading import DesiredView, desired_bearings_W, heading_fix  # noqa: E402
from tests.test_heading import _crb_yaw  # noqa: E402


def _square(size: float, camera: str) -> np.ndarray:
    h = size / 2
    if camera == "forward":
        return np.array([[0.0, h, -3 - h], [0.0, -h, -3 - h], [0.0, -h, -3 + h], [0.0, h, -3 + h]])
    return np.array([[h, h, 0.0], [-h, 0.9 * h, 0.0], [-h, -h, 0.0], [1.1 * h, -h, 0.0]])


def fix_precision() -> None:
    rng = np.random.default_rng(0)
    print("image fix, 1e-3 rad bearing noise, at the set point (std of 400 frames):")
    for camera, size, dist in (("forward", 1.0, 2.0), ("forward", 1.0, 3.0),
                               ("forward", 1.0, 5.0), ("forward", 1.0, 8.0),
                               ("forward", 0.3, 1.5), ("downward", 1.0, 2.0),
                               ("downward", 0.3, 8.0)):
        marks = _square(size, camera)
        if camera == "forward":
            eta, xi = np.array([1.0, 0.0, 0.0]), np.array([-dist, 0.0, -3.0])
        else:
            eta, xi = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -dist])
        view = DesiredView.of(desired_bearings_W(marks, xi), eta)
        d = marks - xi
        p0 = d / np.linalg.norm(d, axis=1, keepdims=True)
        errs, dts = [], []
        for _ in range(400):
            p = p0 + 1e-3 * rng.standard_normal(p0.shape)
            p /= np.linalg.norm(p, axis=1, keepdims=True)
            t0 = time.perf_counter()
            f = heading_fix(p, 0.0, 0.0, view, 0.0, 0.5)
            dts.append(time.perf_counter() - t0)
            errs.append(f.yaw_rad if f.ok else np.nan)
        crb = _crb_yaw(marks, eta, xi, 1e-3)
        print(f"  {camera:8s} {size:.1f} m at {dist:.1f} m: std {np.degrees(np.nanstd(errs)):7.3f}"
              f" deg, Cramer-Rao {np.degrees(crb):7.3f} deg, {np.sum(np.isnan(errs))} "
              f"rejected; {np.median(dts) * 1e6:5.0f} us per fix")


def closed_loop(duration_s: float) -> None:
    from sim_bridge.simulate import load_scenario
    from tests.lawrun_loop import fly

    print(f"\nconfigs/realistic.yaml, daemon tick + plant, {duration_s:.0f} s: error [m] at "
          "10 / 30 / 60 / 120 s")
    for source in ("target", "autopilot"):
        sc = load_scenario(os.path.join(REPO, "configs", "realistic.yaml"),
                           {"heading.source": source})
        xs = np.asarray(sc.controller.desired.xi_star_W_m, dtype=float)
        for bias in (0.0, 5.0, 15.0):
            r = fly(sc, duration_s, bias, physics_rate_hz=1000.0)
            e = r.error_m(xs)
            at = [f"{e[min(np.searchsorted(r.t_s, t), len(e) - 1)]:.4f}"
                  for t in (10, 30, 60, 120) if t <= duration_s]
            print(f"  heading from the {source:9s}, autopilot yaw {bias:4.1f} deg off: "
                  f"{' / '.join(at)}; final heading error of the frame "
                  f"{np.degrees(r.heading_err_rad[-1]):+.3f} deg"
                  f"{'; FAILSAFE ' + r.failsafe if r.failsafe else ''}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--closed-loop", action="store_true")
    ap.add_argument("--duration", type=float, default=120.0)
    a = ap.parse_args()
    fix_precision()
    if a.closed_loop:
        closed_loop(a.duration)


if __name__ == "__main__":
    main()
