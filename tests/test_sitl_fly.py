"""`sim-bridge sitl-fly` on a real SITL (PX4_SITL_DIR / ARDUPILOT_SITL_BIN +
ARDUPILOT_SITL_DEFAULTS; skips cleanly otherwise; ~4 min each, real time, run it under
`flock /tmp/loopback.lock`). The issue's "done when": the daemon with the shipped
defaults engages through the plain hand-over and is within 0.05 m of the set point 60 s
later by SITL truth, at 50 Hz setpoints (mean); and whatever happened, the vehicle ends on the
ground, disarmed."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim_bridge.serve_process import child_env
from tests import sitl_harness as sh


@pytest.mark.parametrize("autopilot", [
    # PX4 SIH: 0.008-0.028 m at 60 s in the session-27 flights of this same command
    # (docs/sitl.md); ArduCopter 0.002-0.003 m
    "px4", "ardupilot"])
def test_sitl_fly_engages_converges_and_lands(tmp_path: Path, autopilot: str) -> None:
    start = sh.px4_sih if autopilot == "px4" else sh.arducopter
    if autopilot == "px4":
        sh.px4_dir()
    else:
        sh.ardupilot_bin()
    out = tmp_path / "out"
    with start(tmp_path):
        # the plain hand-over: sitl-fly holds the vehicle in the control mode as another
        # controller (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS) and the daemon takes over
        # (`companion run --engage --takeover`); PX4's Hold does not hold SIH's truth
        how = ["--handover", "takeover"]
        r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "sitl-fly", "--autopilot",
                            autopilot, "--duration", "60", "--out", str(out), *how],
                           capture_output=True, text=True, env=child_env(), timeout=600)
    m = json.loads((out / "metrics.json").read_text())
    with open(out / "truth.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    # safety first: on the ground (world z = 0 within 0.2 m) and disarmed at the end
    assert m["bridge"]["end_armed"] is False and abs(float(rows[-1]["z_m"])) < 0.2, r.stdout
    # the mean rate: frame-pulled ticks make single intervals 1-40 ms (docs/daemon.md)
    assert (m["setpoint_mean_rate_hz"] or 0.0) > 45.0, m
    assert m["error_at_sitl_s"].get("60", 1e9) < 0.05, (m["error_at_sitl_s"], r.stdout[-3000:])
