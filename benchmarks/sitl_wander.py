"""A SITL flight's wander against what the daemon saw (`sim-bridge sitl-fly` output: the
daemon's tlog and the bridge's truth.csv): every 2 s of servoing, the truth's position
and its error from the set point, the image error |delta1| and delta1, the law's a^ and
the throttle sent, the compass-free heading's offset from the autopilot's yaw, and the
autopilot's attitude estimate minus the truth (roll, pitch). A wander the law sees in the
image (|delta1| following the truth's error) is a force pushing the vehicle; one it does
not see is a frame error (the goal moved). Then the rate loop: the truth's body rates
against the rates the daemon sent (SET_ATTITUDE_TARGET) and the autopilot's own
(ATTITUDE), their low-frequency (1 s mean) difference, and the attitude the truth gains
over the commanded one in 5 and 10 s (the integral of true - sent): a tilt the law did
not ask for, pushing the vehicle with ``g sin(tilt)``. Last, the features' frame against
the truth from 20 s of servoing on (roll and pitch: the autopilot's plus the logged
``roll_off`` / ``pitch_off``; yaw: the autopilot's plus ``hdg_off``), beside the
autopilot's own estimate, and the truth's error and position std over the same span.

    .venv/bin/python benchmarks/sitl_wander.py OUT_DIR [--goal N,E,D] [--every S]
"""

from __future__ import annotations

import argparse
import collections
import csv
import os

import numpy as np
from pymavlink import mavutil

TRUTH_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s",
                 "q_rad_s", "r_rad_s")


def _truth(path: str, columns: tuple[str, ...] = TRUTH_COLUMNS) -> dict[str, np.ndarray]:
    """The truth columns asked for, as floats (the bridge's CSV has text columns too)."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([float(r[c]) for r in rows]) for c in columns}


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
    att, d1, sent = [], [], []
    while (x := m.recv_match(type=["NAMED_VALUE_FLOAT", "ATTITUDE", "DEBUG_FLOAT_ARRAY",
                                   "SET_ATTITUDE_TARGET"])):
        if x.get_type() == "SET_ATTITUDE_TARGET":
            sent.append((x.time_boot_ms * 1e-3, x.body_roll_rate, x.body_pitch_rate,
                         x.body_yaw_rate))
        elif x.get_type() == "ATTITUDE":
            att.append((x.time_boot_ms * 1e-3, x.roll, x.pitch, x.rollspeed, x.pitchspeed,
                        x.yawspeed, x.yaw))
        elif x.get_type() == "DEBUG_FLOAT_ARRAY":
            if x.array_id == 1:  # "ibvs": delta1 at 6..8
                d1.append((x.time_usec * 1e-6, *x.data[6:9]))
        else:
            nvf[x.name].append((x.time_boot_ms * 1e-3, x.value))
    T = _truth(os.path.join(a.out, "truth.csv"))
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
    _rate_loop(np.array(sent), A, T, ie[0, 0] + 5.0, ie[-1, 0])
    _frame(nvf, A, T, ie[0, 0] + 20.0, ie[-1, 0], goal)


def _frame(nvf: dict[str, list[tuple[float, float]]], A: np.ndarray,
           T: dict[str, np.ndarray], t0: float, t1: float, goal: np.ndarray) -> None:
    """The features' frame and the autopilot's estimate against the truth (10 Hz grid)."""
    g = np.arange(t0, t1, 0.1)

    def at(name: str) -> np.ndarray:
        v = np.array(nvf.get(name, [(t0, 0.0), (t1, 0.0)]))
        return np.interp(g, v[:, 0], v[:, 1])

    def wrap_deg(x: np.ndarray) -> np.ndarray:
        return (x + 180.0) % 360.0 - 180.0

    ap = {k: np.degrees(np.interp(g, A[:, 0], np.unwrap(A[:, i]) if k == "yaw" else A[:, i]))
          for k, i in (("roll", 1), ("pitch", 2), ("yaw", 6))}
    tr = {k: np.degrees(np.interp(g, T["t_s"], np.unwrap(T[f"{k}_rad"]) if k == "yaw"
                                  else T[f"{k}_rad"])) for k in ("roll", "pitch", "yaw")}
    off = {"roll": at("roll_off"), "pitch": at("pitch_off"), "yaw": at("hdg_off")}
    print("\nfrom 20 s of servoing on: the features' frame - truth / "
          "the autopilot's estimate - truth (deg, rms and max abs)")
    for k in ("roll", "pitch", "yaw"):
        fe, ae = wrap_deg(ap[k] + off[k] - tr[k]), wrap_deg(ap[k] - tr[k])
        print(f"  {k:5s} frame {np.sqrt(np.mean(fe ** 2)):.2f} / {np.abs(fe).max():.2f}   "
              f"autopilot {np.sqrt(np.mean(ae ** 2)):.2f} / {np.abs(ae).max():.2f}")
    pos = np.stack([np.interp(g, T["t_s"], T[c]) for c in ("x_m", "y_m", "z_m")], 1)
    e = np.linalg.norm(pos - goal, axis=1)
    print(f"truth error over the span: median {np.median(e):.3f} m, p95 "
          f"{np.percentile(e, 95):.3f} m; x, y, z std "
          f"{', '.join(f'{v:.3f}' for v in pos.std(axis=0))} m")


def _rate_loop(S: np.ndarray, A: np.ndarray, T: dict[str, np.ndarray], t0: float, t1: float
               ) -> None:
    """The rate loop's low-frequency tracking, roll / pitch / yaw (50 Hz grid)."""
    g = np.arange(t0, t1, 0.02)
    sent = np.stack([np.interp(g, S[:, 0], S[:, k]) for k in (1, 2, 3)], 1)
    est = np.stack([np.interp(g, A[:, 0], A[:, k]) for k in (3, 4, 5)], 1)
    true = np.stack([np.interp(g, T["t_s"], T[c]) for c in ("p_rad_s", "q_rad_s", "r_rad_s")],
                    1)

    def lowpass_std(x: np.ndarray) -> str:
        k = np.ones(50) / 50.0  # 1 s mean
        y = np.stack([np.convolve(x[:, i], k, "same") for i in range(3)], 1)[50:-50]
        return ", ".join(f"{v:.4f}" for v in y.std(axis=0))

    print("\nrate loop (roll, pitch, yaw; rad/s, the std of 1 s means): true - sent "
          f"{lowpass_std(true - sent)}; autopilot's - sent {lowpass_std(est - sent)}; true - "
          f"autopilot's {lowpass_std(true - est)}; sent itself {lowpass_std(sent)}")
    c = np.cumsum(true - sent, axis=0) * 0.02
    for w in (5.0, 10.0):
        n = int(w / 0.02)
        d = np.degrees((c[n:] - c[:-n]).std(axis=0))
        print(f"tilt gained over the sent rates in {w:.0f} s (std, deg): "
              f"{', '.join(f'{v:.2f}' for v in d)}")


if __name__ == "__main__":
    main()
