"""IBVS section of `analyze` on a tlog written in the daemon's log format (tests/analyze_synth):
image error and time to converge, final error, observer estimates, a^ / rho^, the state
machine timeline and the failsafe with its cause, vision latency; and the report."""

from __future__ import annotations

import base64
import html
import math
import re
from pathlib import Path

import numpy as np
import pytest

from companion.logs.analyze_ibvs import convergence_time
from companion.logs.analyze_load import analyze_log
from companion.logs.report import write_report
from tests import analyze_synth as syn


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("ibvs")
    full, nvf_only = d / "daemon.tlog", d / "daemon_nvf.tlog"
    syn.write_daemon_tlog(full)
    syn.write_daemon_tlog(nvf_only, with_vector=False)
    return {"full": full, "nvf": nvf_only}


def _e(t: float) -> float:
    return float(np.linalg.norm(syn.D0)) * math.exp(-(t - syn.T_SERVO_S) / syn.TAU_S)


@pytest.mark.parametrize("which", ["full", "nvf"])
def test_ibvs_metrics(logs: dict[str, Path], which: str) -> None:
    b = analyze_log(logs[which]).summary.ibvs
    assert b is not None
    assert b.source == ("DEBUG_FLOAT_ARRAY" if which == "full" else "NAMED_VALUE_FLOAT")
    n = int((syn.T_FAILSAFE_S - syn.T_SERVO_S) * syn.LAW_HZ)
    assert b.n_ticks == n and abs(b.law_rate_hz - syn.LAW_HZ) < 1e-3
    # times are since the first record (the heartbeat at 0.001 s)
    t_tick = syn.T_SERVO_S + (0.010 if which == "full" else 0.011) - 0.001
    assert abs(b.t_first_tick_s - t_tick) < 2e-6
    # float32 on the wire: relative 1e-6
    assert b.img_err_initial == pytest.approx(_e(syn.T_SERVO_S), rel=1e-6)
    t_last = syn.T_SERVO_S + (n - 1) / syn.LAW_HZ
    assert b.img_err_final == pytest.approx(_e(t_last), rel=1e-5)
    assert b.converge_threshold == pytest.approx(0.05 * _e(syn.T_SERVO_S), rel=1e-6)
    assert b.t_converge_s == pytest.approx(syn.expected_t_converge_s(), abs=1e-6)  # 4.50 s
    assert b.a_hat_initial == pytest.approx(1.0) and b.rho_hat_initial == pytest.approx(0.5)
    assert b.a_hat_final == pytest.approx(1.0 - 0.2 * (n - 1) / n, rel=1e-6)
    assert b.rho_hat_final == pytest.approx(0.5 + 0.1 * (n - 1) / n, rel=1e-6)
    assert b.T_N_final == pytest.approx(49.0)
    if which == "full":  # the observer's estimates come only with the vector
        assert b.W_hat_final == pytest.approx((0.1 * t_last, -0.2, 0.05), rel=1e-6)
        assert b.F_hat_final[2] == pytest.approx(-9.81 + 0.01 * t_last, rel=1e-6)
    else:
        assert b.W_hat_final == ()
    lat = b.latency_ms
    assert lat is not None
    assert lat.mean == pytest.approx(40.0, abs=0.05) and lat.max == pytest.approx(50.0, abs=0.03)
    assert b.hover_throttle == pytest.approx(0.365)
    # state machine: every phase, from the per-tick NAMED_VALUE_FLOAT "state"
    assert [p.phase for p in b.phases] == ["WAIT_LINK", "WAIT_TARGET", "READY", "PRESTREAM",
                                           "ENGAGING", "SERVO", "FAILSAFE"]
    starts = [p.t_start_s for p in b.phases]
    assert np.allclose(starts, [s for s, _ in syn.PHASES], atol=0.009)
    # transitions from STATUSTEXT; the failsafe's 70-byte text came in two MAVLink 2 chunks
    assert [(t.src, t.dst) for t in b.transitions][-2:] == [("ENGAGING", "SERVO"),
                                                            ("SERVO", "FAILSAFE")]
    assert len(b.failsafes) == 1
    fs = b.failsafes[0]
    assert fs.reason == syn.FAILSAFE_REASON and len(fs.reason) > 50
    assert fs.t_autopilot_s == pytest.approx(syn.T_FAILSAFE_S + syn.BOOT_S)
    assert fs.t_s == pytest.approx(syn.T_FAILSAFE_S + 0.012 - 0.001, abs=1e-6)


def test_convergence_time_rules() -> None:
    t = np.arange(10.0)
    err = np.array([1.0, 0.5, 0.04, 0.2, 0.04, 0.03, 0.02, 0.01, 0.01, 0.01])
    assert convergence_time(t, err, 0.05) == 4.0  # the dip at t=2 does not count
    assert convergence_time(t, np.append(err[:-1], 0.06), 0.05) is None  # not at the end
    assert convergence_time(t, np.full(10, np.nan), 0.05) is None


def test_report_embeds_every_png(logs: dict[str, Path], tmp_path: Path) -> None:
    a = analyze_log(logs["full"])
    files = write_report(a, str(tmp_path), want_json=True)
    names = sorted(Path(p).name for p in files.pngs)
    assert names == sorted(["timeline.png", "attitude.png", "rates.png", "ibvs_image.png",
                            "ibvs_observer.png", "ibvs_adaptation.png"])
    assert sorted(p.name for p in tmp_path.glob("*.png")) == names
    page = Path(files.html).read_text()
    embedded = re.findall(r'<img alt="([^"]+)" src="data:image/png;base64,([^"]+)"', page)
    assert sorted(n for n, _ in embedded) == names
    for name, b64 in embedded:  # each embedded image is byte for byte the PNG written
        assert base64.b64decode(b64) == (tmp_path / name).read_bytes()
    assert html.escape(syn.FAILSAFE_REASON) in page and "time to converge" in page
    assert "SERVO &rarr; FAILSAFE" in page


def test_rates_and_convergence_in_autopilot_time_at_a_speed_up(tmp_path: Path) -> None:
    """A daemon log recorded at a 4x SITL speed-up (records 4x closer in wall time, the
    autopilot's stamps unchanged) reads as the same flight as at real time: setpoint and
    law rates, durations, phase times and the time to converge in autopilot seconds.
    Known answers: the synthetic scenario's (50 Hz law, converged 4.50 s after engaging)."""
    p = tmp_path / "x4.tlog"
    syn.write_daemon_tlog(p, speed=4.0)
    s = analyze_log(p).summary
    assert s.clock == "autopilot" and s.clock_rate == pytest.approx(4.0, rel=1e-4)
    b = s.ibvs
    assert b is not None
    assert b.law_rate_hz == pytest.approx(syn.LAW_HZ, rel=1e-4)  # 200 Hz in wall time
    assert b.t_converge_s == pytest.approx(syn.expected_t_converge_s(), abs=1e-4)
    assert s.setpoints is not None and s.setpoints.rate_hz == pytest.approx(50.0, rel=1e-4)
    assert s.rate("ATTITUDE").active_rate_hz == pytest.approx(50.0, rel=1e-3)
    # first record: the heartbeat at 0.001 s; last: the "state" value of the last tick
    assert s.duration_s == pytest.approx(syn.T_END_S - 1 / syn.LAW_HZ + 0.008 - 0.001,
                                         abs=1e-4)
    starts = [p.t_start_s for p in b.phases]
    assert np.allclose(starts, [t for t, _ in syn.PHASES], atol=0.009)
    assert b.failsafes[0].t_s == pytest.approx(syn.T_FAILSAFE_S + 0.011, abs=1e-4)
    # the same log at real time keeps its record times (no re-stamping)
    q = tmp_path / "x1.tlog"
    syn.write_daemon_tlog(q)
    s1 = analyze_log(q).summary
    assert s1.clock == "log" and s1.clock_rate == pytest.approx(1.0, rel=1e-4)
