"""The loopback with the daemon held to a quarter of one core (issue 14: a companion
board's budget), against the same flight without a quota.

`sim-bridge loopback --daemon-cpu-quota 0.25` in real time (the emulator at 1x, camera
30 fps 640x480 MJPEG), 60 s of servoing, for each autopilot flavour. Printed per flight:
the error at 10/20/40/60 s by the emulator's truth, the setpoint rate while servoing
(SET_ATTITUDE_TARGET in the daemon's tlog, autopilot clock), the frame-to-setpoint latency
(the daemon's own line), its CPU share and how often the quota throttled it. The
reference flight's cgroup allows every core, so its CPU share is measured the same way.

Bounds, from issue 14's done-when before the runs: below 0.06 m at the end, >= 49 Hz.
Needs root (a cgroup).

    .venv/bin/python benchmarks/bench_quota.py [--duration 60] [--quota 0.25]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.logs.reader import read_tlog  # noqa: E402
from sim_bridge.loopback import run_loopback  # noqa: E402

ERROR_BOUND_M = 0.06
RATE_BOUND_HZ = 49.0


def servo_rate_hz(out: Path) -> float:
    """Setpoints per second of autopilot time between SERVO and its end."""
    text = (out / "companion.txt").read_text()
    t0 = float(re.search(r"t=([\d.]+) ENGAGING -> SERVO", text).group(1))
    t1 = float(re.search(r"t=([\d.]+) SERVO -> ", text).group(1))
    sp = read_tlog(out / "companion.tlog", types=["SET_ATTITUDE_TARGET"]).columns[
        "SET_ATTITUDE_TARGET"]
    ts = sp.fields["time_boot_ms"] * 1e-3
    n = int(np.sum((ts >= t0) & (ts <= t1)))
    return n / (t1 - t0)


def fly(autopilot: str, duration_s: float, quota: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        r = run_loopback(tmp, autopilot, 1.0, duration_s, progress=False,
                         daemon_cpu_quota=quota)
        out = Path(tmp)
        lat = re.search(r"latency frame received -> setpoint sent: median ([\d.]+) ms, p99 "
                        r"([\d.]+) ms", (out / "companion.txt").read_text())
        q = json.loads((out / "quota.json").read_text())
        return {"final_m": r.final_position_error_m, "at": r.error_at_s,
                "rate_hz": servo_rate_hz(out), "lat": lat.groups() if lat else None,
                "converged": r.converged, "quota": q}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--quota", type=float, default=0.25)
    a = ap.parse_args()
    free = float(os.cpu_count() or 1)  # the reference: a cgroup allowed every core
    for autopilot in ("px4", "ardupilot"):
        for quota in (free, a.quota):
            f = fly(autopilot, a.duration, quota)
            at = ", ".join(f"{k} s {v:.3f} m" for k, v in f["at"].items())
            lat = f"median {f['lat'][0]} ms, p99 {f['lat'][1]} ms" if f["lat"] else "-"
            q = f["quota"]
            cpu = (f"{100 * q['daemon_cpu_share']:.1f} % of a core, throttled in "
                   f"{q['throttled_periods']} of {q['periods']} periods")
            ok = f["final_m"] < ERROR_BOUND_M and f["rate_hz"] >= RATE_BOUND_HZ
            print(f"{autopilot:9s} quota {quota:4g} core: {at}; setpoints "
                  f"{f['rate_hz']:.1f} Hz; latency {lat}; {cpu}; converged "
                  f"{f['converged']}; bounds (< {ERROR_BOUND_M} m, >= {RATE_BOUND_HZ} Hz): "
                  f"{'PASS' if ok else 'FAIL'}", flush=True)


if __name__ == "__main__":
    main()
