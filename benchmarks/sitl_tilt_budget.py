"""Where a SITL flight's unasked tilt comes from (`sim-bridge sitl-fly` output: the
daemon's tlog and the bridge's truth.csv), from 20 s of servoing on.

The daemon's ticks are replayed from the tlog (companion.logs.replay: the same code on
the same numbers) to recover the attitude tracking's integral ``R_int`` (the attitude the
law asked for) and the features' frame ``R^``; the truth's attitude is interpolated at
each tick. Printed per axis (roll, pitch; deg: rms, std of 1 s means, max abs):

- truth - asked (``log(R_int^T R_true)``): the tilt that pushes the vehicle,
- truth - frame: the frame's error (the EKF's, less the target's correction),
- frame - asked: what the tracking has not yet removed (the rate loop's error);

and the autopilot's tilt error as a random walk: ``q`` (rad^2/s) from the means of
ATTITUDE minus truth over blocks of 0.5, 1 and 2 s (``var(diff of block means) /
block``; the same for every block length if it is a random walk), with the tilt gain
``sqrt(q / (r dt))`` it asks for at 0.1 deg fixes at 30 Hz (companion.ibvs.wander);
last, the compass-free heading filter's estimates of the gyro's yaw-rate bias: the
image's integrator and the bias from the autopilot's heading (companion.ibvs.yaw_bias;
the ticks it left out).

    .venv/bin/python benchmarks/sitl_tilt_budget.py OUT_DIR
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

from companion.frames import log_so3, quat_wxyz_to_R
from companion.logs import replay as rp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sitl_wander import _truth  # the truth.csv reader beside


def _replayed(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                  np.ndarray, int]:
    """Tick times, ``R_int``, the frame ``R^``, the heading filter's yaw-rate bias
    estimates (the image's and the autopilot's; NaN: the autopilot's yaw) of each
    servoing tick, and the autopilot's yaw increments left out at the end."""
    t, r_int, r_frame, bias, ap_bias, left_out = [], [], [], [], [], 0
    for k in rp.ticks(path):
        if k.out is None or k.sess is None:
            continue
        if k.sess.tracker is None:
            raise SystemExit(f"{path}: flown without attitude tracking")
        t.append(k.inp.t_s)
        r_int.append(k.sess.tracker.R_int.copy())
        r_frame.append(k.out.state.R_WB.copy())
        h = k.sess.heading
        bias.append(math.nan if h is None else h.gyro_bias_rad_s)
        ap_bias.append(math.nan if h is None else h.ap_bias.bias_rad_s)
        left_out = 0 if h is None else h.ap_bias.left_out
    return (np.array(t), np.array(r_int), np.array(r_frame), np.array(bias),
            np.array(ap_bias), left_out)


def _rp_deg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Roll/pitch part of ``log(A^T B)`` per row, deg."""
    return np.degrees(np.array([log_so3(a.T @ b)[:2] for a, b in zip(A, B, strict=True)]))


def _one_s_std(x: np.ndarray, per_s: int) -> np.ndarray:
    k = np.ones(per_s) / per_s
    y = np.stack([np.convolve(x[:, i], k, "valid") for i in range(x.shape[1])], 1)
    return y.std(axis=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    a = ap.parse_args()
    T = _truth(os.path.join(a.out, "truth.csv"),
               ("t_s", "qw", "qx", "qy", "qz", "roll_rad", "pitch_rad", "yaw_rad"))
    tt = T["t_s"]
    q = np.stack([T[c] for c in ("qw", "qx", "qy", "qz")], 1)
    t, r_int, r_frame, bias, ap_bias, left_out = _replayed(
        os.path.join(a.out, "companion.tlog"))
    idx = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
    r_true = np.array([quat_wxyz_to_R(q[i]) for i in idx])
    m = t > t[0] + 20.0
    per_s = max(1, round(1.0 / float(np.median(np.diff(t)))))
    print(f"{a.out}: {int(m.sum())} ticks from 20 s of servoing on (roll, pitch; deg)")
    for name, x in (("truth - asked", _rp_deg(r_int, r_true)),
                    ("truth - frame", _rp_deg(r_frame, r_true)),
                    ("frame - asked", _rp_deg(r_int, r_frame))):
        x = x[m]
        print(f"  {name:14s} rms {_fmt(np.sqrt((x ** 2).mean(axis=0)))}   1 s means std "
              f"{_fmt(_one_s_std(x, per_s))}   max {_fmt(np.abs(x).max(axis=0))}")
    _, err = _attitude_minus_truth(a.out, T)
    _wander(err)
    _heading_drift(err)
    for name, b in (("the image's integrator", bias),
                    ("the bias from the autopilot's heading", ap_bias)):
        at = [f"{1e3 * b[min(len(t) - 1, int(np.searchsorted(t, t[0] + x)))]:+.2f}"
              for x in (30.0, 60.0, 90.0)]
        print(f"  yaw-rate bias, {name}, at 30 / 60 / 90 s of servoing: "
              f"{' / '.join(at)} mrad/s, at the end {1e3 * b[-1]:+.2f}, range over 20 s on "
              f"[{1e3 * np.nanmin(b[m]):+.2f}, {1e3 * np.nanmax(b[m]):+.2f}] mrad/s")
    print(f"  the autopilot's yaw increments left out (reset, stale or noise): {left_out}")


def _fmt(v: np.ndarray) -> str:
    return " / ".join(f"{x:.3f}" for x in v)


def _attitude_minus_truth(out: str, T: dict[str, np.ndarray]
                          ) -> tuple[np.ndarray, np.ndarray]:
    """ATTITUDE minus truth (roll, pitch, yaw; rad, yaw wrapped) on a 30 Hz grid from 5 s
    after the first ATTITUDE to 5 s before the last: the grid and the errors."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(os.path.join(out, "companion.tlog"), dialect="ardupilotmega")
    att = []
    while (x := m.recv_match(type="ATTITUDE")):
        att.append((x.time_boot_ms * 1e-3, x.roll, x.pitch, x.yaw))
    A = np.array(att)
    _, first = np.unique(A[:, 0], return_index=True)
    A = A[first]
    g = np.arange(A[0, 0] + 5.0, A[-1, 0] - 5.0, 1.0 / 30.0)
    err = [np.interp(g, A[:, 0], A[:, k]) - np.interp(g, T["t_s"], T[c])
           for k, c in ((1, "roll_rad"), (2, "pitch_rad"))]
    yaw = np.interp(g, A[:, 0], np.unwrap(A[:, 3])) - np.interp(
        g, T["t_s"], np.unwrap(T["yaw_rad"]))
    err.append(np.remainder(yaw + np.pi, 2 * np.pi) - np.pi)
    return g, np.stack(err, 1)


def _wander(err: np.ndarray) -> None:
    """The autopilot's tilt error's random-walk intensity, from ATTITUDE minus truth."""
    for block in (0.5, 1.0, 2.0):
        n = round(block * 30)
        k = len(err) // n
        means = err[:k * n, :2].reshape(k, n, 2).mean(axis=1)
        qs = np.mean(np.diff(means, axis=0) ** 2, axis=0) / block
        gains = [math.sqrt(x * 30.0) / math.radians(0.1) for x in qs]
        print(f"  autopilot's tilt error, {block:g} s blocks: q {qs[0]:.2e} / {qs[1]:.2e} "
              f"rad^2/s -> gain at 0.1 deg fixes, 30 Hz: {gains[0]:.0f} / {gains[1]:.0f} 1/s")


def _heading_drift(err: np.ndarray) -> None:
    """Is the autopilot's yaw rate bias-free (companion.ibvs.yaw_bias)? Its error's 10 s
    means, and the rate between the first and the last."""
    yaw = np.degrees(err[:, 2])
    k = len(yaw) // 300
    means = yaw[:k * 300].reshape(k, 300).mean(axis=1)
    print("  autopilot's yaw - truth, 10 s means (deg): " +
          " ".join(f"{x:+.2f}" for x in means) +
          f"; its rate over the last {10 * (k - 1)} s: "
          f"{1e3 * math.radians(means[-1] - means[0]) / max(10.0 * (k - 1), 1e-9):+.2f} mrad/s")


if __name__ == "__main__":
    main()
