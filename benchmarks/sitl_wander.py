"""A SITL flight's wander against what the daemon saw (`sim-bridge sitl-fly` output: the
daemon's tlog and the bridge's truth.csv): every 2 s of servoing, the truth's position
and its error from the set point, the image error |delta1| and delta1, the law's a^ and
the throttle sent, the compass-free heading's offset from the autopilot's yaw, and the
autopilot's attitude estimate minus the truth (roll, pitch). A wander the law sees in the
image (|delta1| following the truth's error) is a force pushing the vehicle; one it does
not see is a frame error (the goal moved).

    .venv/bin/python benchmarks/sitl_wander.py OUT_DIR [--goal N,E,D] [--every S]
"""

from __future__ import annotations

import argparse
import collections
import os

import numpy as np
from pymavlink import mavutil


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--goal", default="-3,0,-3")
    ap.add_argument("--every", type=float, default=2.0)
    a = ap.parse_args()
    goal = np.array([float(x) for x in a.goal.split(",")])
    m = mavutil.mavlink_connection(os.path.join(a.out, "companion.tlog"),
                                   dialect="ardupilotmega")
    nvf: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)
    att, d1 = [], []
    while (x := m.recv_match(type=["NAMED_VALUE_FLOAT", "ATTITUDE", "DEBUG_FLOAT_ARRAY"])):
        if x.get_type() == "ATTITUDE":
            att.append((x.time_boot_ms * 1e-3, x.roll, x.pitch))
        elif x.get_type() == "DEBUG_FLOAT_ARRAY":
            if x.array_id == 1:  # "ibvs": delta1 at 6..8
                d1.append((x.time_usec * 1e-6, *x.data[6:9]))
        else:
            nvf[x.name].append((x.time_boot_ms * 1e-3, x.value))
    T = np.genfromtxt(os.path.join(a.out, "truth.csv"), delimiter=",", names=True,
                      dtype=None, encoding=None)
    t = T["t_s"]
    ie = np.array(nvf["img_err"])
    ts = np.arange(ie[0, 0] + a.every, ie[-1, 0], a.every)
    pos = np.stack([np.interp(ts, t, T[c]) for c in ("x_m", "y_m", "z_m")], 1)
    A, D = np.array(att), np.array(d1)
    er = np.interp(ts, A[:, 0], A[:, 1] - np.interp(A[:, 0], t, T["roll_rad"]))
    ep = np.interp(ts, A[:, 0], A[:, 2] - np.interp(A[:, 0], t, T["pitch_rad"]))
    col = {k: np.interp(ts, *np.array(nvf[k]).T) for k in ("img_err", "a_hat", "thr",
                                                           "hdg_off")}
    print("| servo s | x, y, z m | error m | abs(delta1) | delta1 | a^ | throttle | heading "
          "offset deg | roll, pitch error deg |\n|---|---|---|---|---|---|---|---|---|")
    for i, tt in enumerate(ts):
        dv = D[min(int(np.searchsorted(D[:, 0], tt)), len(D) - 1), 1:]
        print(f"| {tt - ie[0, 0]:.0f} | {pos[i, 0]:.3f}, {pos[i, 1]:.3f}, {pos[i, 2]:.3f} | "
              f"{np.linalg.norm(pos[i] - goal):.3f} | {col['img_err'][i]:.3f} | "
              f"{dv[0]:+.3f}, {dv[1]:+.3f}, {dv[2]:+.3f} | {col['a_hat'][i]:.3f} | "
              f"{col['thr'][i]:.3f} | {col['hdg_off'][i]:.1f} | {np.degrees(er[i]):+.2f}, "
              f"{np.degrees(ep[i]):+.2f} |")
    e = np.linalg.norm(pos - goal, axis=1)
    c = np.corrcoef(e, col["img_err"])[0, 1]
    print(f"\ncorrelation of the truth's error with abs(delta1): {c:.2f}; truth std x, y, z "
          f"{', '.join(f'{v:.3f}' for v in pos.std(axis=0))} m")


if __name__ == "__main__":
    main()
