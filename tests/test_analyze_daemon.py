"""`analyze` on a real daemon tlog: `sim-bridge serve` (PX4) and `companion run` as two
processes in lockstep (tests/daemon_harness.fly), an occlusion injected by the emulator so the
daemon fails safe. The IBVS section must show the daemon's own account: every transition
and failsafe it printed on stdout (with its cause), the law ticks, the fallback to Hold."""

from __future__ import annotations

import html
import re
from pathlib import Path

import numpy as np
import pytest

from companion.logs.analyze_load import analyze_log
from companion.logs.report import write_report
from tests.daemon_harness import Flight, fly, tlog_messages

_LINE = re.compile(r"^companion: t=([\d.]+) (\w+) -> (\w+): (.*)$")


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return fly(tmp_path_factory.mktemp("daemon"), "px4", servo_s=60.0,
               linger_s=1.5, faults=[{"kind": "occlusion", "marks": [0], "start_s": 9.0}])


def test_ibvs_section_matches_the_daemon(flight: Flight, tmp_path: Path) -> None:
    printed = [m.groups() for ln in flight.stdout.splitlines() if (m := _LINE.match(ln))]
    assert any(dst == "FAILSAFE" for _, _, dst, _ in printed), flight.stdout
    a = analyze_log(flight.out / "companion.tlog")
    s, b = a.summary, a.summary.ibvs
    assert b is not None and b.source == "DEBUG_FLOAT_ARRAY"
    # every transition the daemon printed, with its autopilot time and reason
    assert [(f"{t.t_autopilot_s:.2f}", t.src, t.dst, t.reason) for t in b.transitions] \
        == printed
    fs = [p for p in printed if p[2] == "FAILSAFE"]
    assert [(f"{t.t_autopilot_s:.2f}", t.reason) for t in b.failsafes] == \
        [(p[0], p[3]) for p in fs]
    phases = [p.phase for p in b.phases]
    assert phases.index("SERVO") < phases.index("FAILSAFE")
    # law ticks at the control rate, 50 Hz of autopilot time (analyze re-stamps a log
    # flown at a speed-up in the autopilot's clock); how many depends on when the loaded
    # machine let the daemon engage (38 .. 420 seen)
    assert b.n_ticks >= 10 and abs(b.law_rate_hz - 50.0) < 0.15 * 50.0
    assert b.latency_ms is not None and 0.0 < b.latency_ms.p50 < 200.0
    assert b.hover_throttle is not None and 0.3 < b.hover_throttle < 0.45
    # the sink monitor's samples (VFR_HUD at 20 Hz while servoing): the emulator's vertical
    # speed is its truth and its thrust the daemon's map; against the model at the hover
    # estimate's bound (1.35 x) the deficit is near g (1 - 1 / 1.35) = -2.5 m/s^2, far
    # below the 0.8 limit, and the approach sinks < 0.3 m/s (docs/figures/
    # bench_scenes.txt: 0.24 m/s in this scene). The hover estimate stays within 5 % of
    # the measured hover (the emulator gives the thrust the map expects)
    nvf0 = a.tlog["NAMED_VALUE_FLOAT"] if a.tlog else None
    assert nvf0 is not None
    n_sink = int(np.sum(nvf0.fields["name"] == "sink_m_s"))
    assert b.sink_m_s is not None and n_sink >= 10 and 0.0 < b.sink_m_s.max < 0.3
    assert b.sink_deficit_m_s2 is not None and -4.0 < b.sink_deficit_m_s2.max < -1.0
    he = b.hover_estimate
    assert he is not None and b.hover_throttle is not None
    assert b.hover_throttle * 0.95 < he.p50 <= he.max < b.hover_throttle * 1.05
    # the vector and the NAMED_VALUE_FLOATs carry the same state, tick by tick
    nvf = a.tlog["NAMED_VALUE_FLOAT"] if a.tlog else None
    assert nvf is not None
    e = nvf.fields["value"][nvf.fields["name"] == "img_err"].astype(np.float64)
    assert a.ibvs_series is not None and len(e) == b.n_ticks
    assert np.allclose(e, a.ibvs_series.img_err, rtol=1e-6)
    # the autopilot's side: OFFBOARD while servoing, Hold (pymavlink: LOITER) after
    assert s.mode_sequence[-2:] == ("OFFBOARD", "LOITER")
    hold = s.modes[-1].t_start_s
    assert 0.0 <= hold - b.failsafes[0].t_s < 1.0
    sp = s.setpoints
    assert sp is not None and (sp.sysid, sp.compid) == (1, 191)
    # gaps (a loaded machine makes some) are the intervals pymavlink's reading shows too,
    # in the analysis' clock: the record times themselves in real time, re-stamped in the
    # autopilot's clock when the flight ran at another rate (lockstep: as fast as the
    # machine allows, so a loaded machine's wall-clock gaps are not the vehicle's)
    ref = np.array([m._timestamp for m in tlog_messages(flight.out / "companion.tlog",
                                                        {"SET_ATTITUDE_TARGET"})])
    assert len(ref) == sp.count
    assert a.tlog is not None
    t_an = a.tlog.columns["SET_ATTITUDE_TARGET"].t_s
    if s.clock == "log":
        assert np.allclose(t_an, ref, atol=2e-6)
    else:
        assert s.clock == "autopilot" and np.all(np.diff(t_an) >= 0.0)
    dt = np.diff(t_an)
    want = dt[dt > sp.gap_threshold_s]
    assert len(sp.gaps) == len(want)
    assert np.allclose([g.duration_s for g in sp.gaps], want, atol=2e-6)
    assert sp.t_last_s <= b.failsafes[0].t_s + 0.05  # no setpoint after the failsafe
    lq = {(q.sysid, q.compid): q for q in s.links}
    assert lq[(1, 191)].lost == 0 and lq[(1, 191)].unsequenced > 0  # log-only state
    page = Path(write_report(a, str(tmp_path)).html).read_text()
    for _, src, _, reason in fs:
        assert f"{src} &rarr; FAILSAFE: {html.escape(reason)}" in page
    assert (f"<td>{b.sink_m_s.p95:.2f} / {b.sink_m_s.max:.2f}, "
            f"{b.sink_deficit_m_s2.p95:.2f} / {b.sink_deficit_m_s2.max:.2f}</td>") in page


def test_replay_reproduces_a_flight_that_failed_safe(flight: Flight) -> None:
    """The field-failure use of `companion replay`: a session that ended in FAILSAFE
    (occlusion) re-runs to float32 rounding, up to the last step before the handover."""
    from companion.logs.replay import replay

    r = replay(flight.out / "companion.tlog")
    assert r.reproduced, (r.first_divergence_t_s, r.first_divergence_field)
    assert r.n_sessions == 1 and r.n_compared >= 10 and not r.lost_input_t_s
    # the logged steps stop at the failsafe: the last compared tick is before it
    printed = [m.groups() for ln in flight.stdout.splitlines() if (m := _LINE.match(ln))]
    t_fs = next(float(t) for t, _, dst, _ in printed if dst == "FAILSAFE")
    assert r.series.t_s[-1] <= t_fs + 1e-3
