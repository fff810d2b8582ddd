"""`sim-bridge loopback`: the product's main job on the built-in emulator — two real
processes, real MAVLink over UDP and MJPEG over HTTP — converges, measured from the
emulator's ground truth."""

from __future__ import annotations

import json

import pytest

from sim_bridge.loopback import run_loopback


@pytest.mark.parametrize("autopilot", ["px4"])  # ArduPilot: tests/test_daemon_loopback.py
def test_loopback_converges(tmp_path, monkeypatch, autopilot):
    """The tool at 2x, 25 s of servoing from xi0 (2.69 m away): measured 0.056 m at 20 s
    for both flavours (the remaining ~5 cm is the emulator's 1 deg reported-yaw error
    turning q*); settled below 0.1 m 17 s after engaging."""
    # 2x: faster speed-ups were seen to starve the processes on a loaded 2-core machine
    monkeypatch.chdir(tmp_path)  # a relative --out, as in the README
    r = run_loopback("out", autopilot, speed=2.0, duration_s=25.0, progress=False)
    tmp_path = tmp_path / "out"
    assert r.daemon_exit_code == 0
    assert any("-> SERVO" in x for x in r.transitions)
    assert any("SERVO -> DONE" in x for x in r.transitions)
    assert r.error_at_s["20"] < 0.15
    assert r.final_position_error_m < 0.15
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
