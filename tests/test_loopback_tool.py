"""`sim-bridge loopback`: the product's main job on the built-in emulator — two real
processes, real MAVLink over UDP / TCP and MJPEG over HTTP — converges, measured from the
emulator's ground truth. In lockstep (the emulator waits for the daemon's answer at each
sync point) a flight is the same on an idle and on a loaded machine, byte for byte; one
real-time flight checks what lockstep cannot: the product on the wall clock."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.loopback import run_loopback
from tests.daemon_harness import fly


@pytest.mark.parametrize("autopilot", ["px4"])  # ArduPilot: tests/test_daemon_loopback.py
def test_loopback_converges(tmp_path, monkeypatch, autopilot):
    """The tool in lockstep, 25 s of servoing from xi0 (2.69 m away): measured 0.017 m at
    20 s (the remaining ~2 cm is the emulator's 1 deg reported-yaw error turning q*);
    settled below 0.1 m 16.4 s after engaging."""
    monkeypatch.chdir(tmp_path)  # a relative --out, as in the README
    r = run_loopback("out", autopilot, speed=0.0, duration_s=25.0, progress=False,
                     lockstep=True)
    tmp_path = tmp_path / "out"
    assert r.daemon_exit_code == 0
    assert any("-> SERVO" in x for x in r.transitions)
    assert any("SERVO -> DONE" in x for x in r.transitions)
    assert r.error_at_s["20"] < 0.06  # issue 12's bound for a loopback flight
    assert r.final_position_error_m < 0.06
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["final_position_error_m"] == r.final_position_error_m
    # the same keys as `sim-bridge simulate`
    for key in ("final_position_error_m", "max_position_error_m", "settle_time_s",
                "converged", "final_image_error", "observer_error_final",
                "max_body_rate_rad_s", "min_thrust_N", "max_thrust_N"):
        assert key in m
    assert m["converged"] is True and m["settle_time_s"] < 25.0
    assert m["final_image_error"] < 0.01  # |delta1| at rest, from the daemon's tlog
    assert m["observer_error_final"] < 0.05  # |W - W^| + |F - F^| vs ground truth
    assert 0.8 * 49.05 < m["min_thrust_N"] <= m["max_thrust_N"] < 1.2 * 49.05
    assert (tmp_path / "position.png").stat().st_size > 10_000
    assert (tmp_path / "companion.tlog").stat().st_size > 100_000


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_lockstep_flights_are_identical(tmp_path: Path, autopilot: str) -> None:
    """Two lockstep flights of one config: the same metrics.json and the same ground
    truth, byte for byte (UDP for PX4, TCP for ArduPilot), whatever else the machine
    does meanwhile."""
    runs = [run_loopback(str(tmp_path / f"r{i}"), autopilot, speed=0.0, duration_s=3.0,
                         progress=False, lockstep=True) for i in (1, 2)]
    assert all(r.daemon_exit_code == 0 for r in runs)
    assert any("SERVO -> DONE" in x for x in runs[0].transitions)
    a, b = ((tmp_path / f"r{i}" / "metrics.json").read_bytes() for i in (1, 2))
    assert len(a) > 500 and a == b
    # the ground truth up to the daemon's hand-back (after it exits the emulator runs on
    # the wall clock until stopped: that tail's length is the machine's)
    t_done = float(next(x for x in runs[0].transitions if "SERVO -> DONE" in x)
                   .split()[1][2:])
    rows = [[r for r in (tmp_path / f"r{i}" / "truth.csv").read_text().splitlines()[1:]
             if float(r.split(",", 1)[0]) <= t_done] for i in (1, 2)]
    assert len(rows[0]) > 0.9 * 100 * t_done and rows[0] == rows[1]  # 100 Hz truth


def test_real_time_flight_at_the_product_defaults(tmp_path: Path) -> None:
    """Real time (1x) at the product's defaults (attitude_stale_s 0.2 s). Bounds follow
    the achieved speed: when the emulator kept real time (it gave up at most 0.1 s of
    simulated time to stalls, half of attitude_stale_s) the flight converges as in
    lockstep (< 0.15 m after 20 s of servoing, no failsafe); when the machine could not
    keep it, a failsafe on stale telemetry is the right answer, and either way the
    vehicle never gets further than 0.3 m beyond its start distance and ends held."""
    f = fly(tmp_path, "px4", speed=1.0, servo_s=20.0, lockstep=False,
            daemon_set=("link.attitude_stale_s=0.2",))
    late = float(f.status["late_s"])
    t, e = f.truth["t_s"], f.err_m()
    ctl = np.array([m == "OFFBOARD" for m in f.modes])
    assert ctl.any(), f.stdout
    assert e.max() <= e[0] + 0.3, (e.max(), e[0])
    assert f.modes[-1] == "AUTO_LOITER", f.modes[-1]
    failsafe = "-> FAILSAFE" in f.stdout
    if late <= 0.1:
        assert not failsafe, f.stdout
        assert e[ctl][-1] < 0.15, e[ctl][-1]
        assert t[ctl][-1] - t[ctl][0] >= 19.5
    elif failsafe:
        assert "attitude" in f.stdout or "target lost" in f.stdout, f.stdout
