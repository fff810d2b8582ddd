"""The engage / failsafe state machine (pure), the hover-throttle measurement and the
attitude history / tracking, with numbers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.daemon.attitude import AttitudeHistory, AttitudeTracker
from companion.daemon.hover import HoverEstimate, HoverParams
from companion.daemon.states import Inputs, MachineParams, MachineState, Phase, advance
from companion.frames import euler_to_R_WB, exp_so3, log_so3
from companion.link.autopilot import ModeKind

P = MachineParams()
DT = 0.02
OK = Inputs(t_s=0.0, link_ok=True, attitude_ok=True, armed=True, mode=ModeKind.SAFE,
            target_age_s=0.03)


def run(s: MachineState, inp: Inputs, t0: float, t1: float):
    """Tick at 50 Hz over [t0, t1); returns the state and all decisions."""
    ds = []
    for k in range(round((t1 - t0) / DT)):
        d = advance(s, replace(inp, t_s=t0 + k * DT), P)
        s = d.state
        ds.append(d)
        inp = replace(inp, engage_event=False)
    return s, ds


def engaged(t_engage: float = 1.0) -> tuple[MachineState, float]:
    """Drive a fresh machine to SERVO; returns (state, time)."""
    s, _ = run(MachineState(), OK, 0.0, t_engage)
    assert s.phase is Phase.READY
    s, _ = run(s, replace(OK, engage_event=True), t_engage, t_engage + 1.3)
    assert s.phase is Phase.ENGAGING
    t = t_engage + 1.3
    d = advance(s, replace(OK, t_s=t, mode=ModeKind.CONTROL), P)
    assert d.state.phase is Phase.SERVO and d.init_law and d.run_law
    return d.state, t


def test_starts_passive_and_never_engages_without_an_event() -> None:
    s, ds = run(MachineState(), OK, 0.0, 10.0)
    assert s.phase is Phase.READY
    assert not any(d.send_setpoint or d.request for d in ds)
    # a restart sees the vehicle already flying in OFFBOARD: it stays passive
    s, ds = run(MachineState(), replace(OK, mode=ModeKind.CONTROL), 0.0, 5.0)
    assert s.phase is Phase.READY and not any(d.send_setpoint for d in ds)


def test_wait_link_then_target_then_prereq() -> None:
    s, _ = run(MachineState(), replace(OK, link_ok=False), 0.0, 1.0)
    assert s.phase is Phase.WAIT_LINK
    s, _ = run(s, replace(OK, target_age_s=None), 1.0, 2.0)
    assert s.phase is Phase.WAIT_TARGET
    s, _ = run(s, replace(OK, prereq_ok=False, prereq_detail="hover throttle"), 2.0, 3.0)
    assert s.phase is Phase.WAIT_TARGET
    s, _ = run(s, replace(OK, armed=False), 3.0, 4.0)
    assert s.phase is Phase.WAIT_TARGET
    # an engage arriving while waiting is kept and acted on once all holds
    s, _ = run(s, replace(OK, target_age_s=None, engage_event=True), 4.0, 4.1)
    assert s.phase is Phase.WAIT_TARGET and s.engage_pending
    d = advance(s, replace(OK, t_s=4.2), P)
    assert d.state.phase is Phase.PRESTREAM and d.send_setpoint and not d.run_law


def test_prestream_lasts_1_2_s_then_requests_the_control_mode() -> None:
    s, _ = run(MachineState(), OK, 0.0, 1.0)
    s, ds = run(s, replace(OK, engage_event=True), 1.0, 2.4)
    phases = [d.state.phase for d in ds]
    n_pre = phases.count(Phase.PRESTREAM)
    assert n_pre * DT == pytest.approx(1.2, abs=DT + 1e-9)
    reqs = [(round(1.0 + k * DT, 2), d.request) for k, d in enumerate(ds) if d.request]
    assert reqs[0] == (2.2, "control")
    assert all(d.send_setpoint for d in ds)  # setpoints stream through PRESTREAM/ENGAGING
    # retried every 0.5 s while the autopilot does not switch
    s, ds = run(s, OK, 2.4, 3.6)
    t_req = [2.4 + k * DT for k, d in enumerate(ds) if d.request]
    assert len(t_req) == 2
    assert np.diff([2.2, *t_req]) == pytest.approx([0.5, 0.5], abs=DT + 1e-9)


def test_refused_control_mode_fails_safe_after_the_timeout() -> None:
    s, _ = run(MachineState(), OK, 0.0, 1.0)
    s, _ = run(s, replace(OK, engage_event=True), 1.0, 2.3)
    s, ds = run(s, OK, 2.3, 2.3 + P.mode_timeout_s + 0.1)
    assert s.phase is Phase.FAILSAFE and "refused" in s.cause
    assert ds[-1].request is None or ds[-1].request == "safe"
    assert not ds[-1].send_setpoint


@pytest.mark.parametrize("change,cause", [
    ({"link_ok": False}, "link lost"),
    ({"attitude_ok": False}, "attitude stream stale"),
    ({"target_age_s": 0.51}, "target lost"),
    ({"law_fault": "the law produced a non-finite command"}, "non-finite"),
    ({"monitor_trip": "Q > sigma I lost: lambda_min(Q) = 0.1"}, "Q > sigma I"),
    ({"monitor_trip": "command saturated for 2.00 s"}, "saturated"),
])
def test_every_failsafe_stops_commanding_and_requests_the_safe_mode(change, cause) -> None:
    s, t = engaged()
    s, ds = run(s, replace(OK, mode=ModeKind.CONTROL), t, t + 1.0)
    assert s.phase is Phase.SERVO and all(d.run_law for d in ds)
    d = advance(s, replace(OK, t_s=t + 1.0, mode=ModeKind.CONTROL, **change), P)
    assert d.state.phase is Phase.FAILSAFE and cause in d.state.cause
    assert d.request == "safe" and not d.send_setpoint
    # latched: no setpoint ever again, safe mode re-requested every 0.5 s until it shows
    s, ds = run(d.state, replace(OK, mode=ModeKind.CONTROL), t + 1.0 + DT, t + 3.0)
    assert s.phase is Phase.FAILSAFE and not any(x.send_setpoint for x in ds)
    assert 3 <= sum(x.request == "safe" for x in ds) <= 4
    s, ds = run(s, OK, t + 3.0, t + 10.0)  # safe mode shown: nothing more
    assert s.phase is Phase.FAILSAFE and not any(x.send_setpoint or x.request for x in ds)


def test_target_lost_trips_after_the_configured_time_not_before() -> None:
    s, t = engaged()
    d = advance(s, replace(OK, t_s=t + 0.1, mode=ModeKind.CONTROL, target_age_s=0.49), P)
    assert d.state.phase is Phase.SERVO
    d = advance(d.state, replace(OK, t_s=t + 0.12, mode=ModeKind.CONTROL,
                                 target_age_s=0.51), P)
    assert d.state.phase is Phase.FAILSAFE


def test_pilot_mode_change_goes_passive_at_once_and_needs_a_new_engage() -> None:
    s, t = engaged()
    d = advance(s, replace(OK, t_s=t + 0.02, mode=ModeKind.OTHER), P)
    assert d.state.phase is Phase.PASSIVE and not d.send_setpoint and d.request is None
    s, ds = run(d.state, OK, t + 0.04, t + 10.0)
    assert s.phase is Phase.PASSIVE and not any(x.send_setpoint or x.request for x in ds)
    s, ds = run(s, replace(OK, engage_event=True), t + 10.0, t + 10.1)
    assert ds[0].state.phase is Phase.WAIT_LINK and s.phase is Phase.PRESTREAM


def test_stop_request_hands_over() -> None:
    s, t = engaged()
    d = advance(s, replace(OK, t_s=t + 0.02, mode=ModeKind.CONTROL, stop_request="SIGTERM"), P)
    assert d.state.phase is Phase.DONE and d.request == "safe" and not d.send_setpoint
    d2 = advance(d.state, replace(OK, t_s=t + 0.04, mode=ModeKind.CONTROL), P)
    assert d2.state.phase is Phase.DONE and not d2.send_setpoint


def test_stop_before_commanding_never_touches_the_mode() -> None:
    """Found by the fault matrix: a passive daemon (restarted, never engaged) switched the
    pilot's GUIDED_NOGPS to LOITER when it was stopped."""
    s = MachineState()
    s, ds = run(s, replace(OK, mode=ModeKind.CONTROL), 0.0, 2.0)
    assert not any(x.request for x in ds)
    d = advance(s, replace(OK, t_s=2.0, mode=ModeKind.CONTROL, stop_request="SIGTERM"), P)
    assert d.state.phase is Phase.DONE and d.request is None
    s, ds = run(d.state, replace(OK, mode=ModeKind.CONTROL), 2.02, 5.0)
    assert s.phase is Phase.DONE and not any(x.request or x.send_setpoint for x in ds)


def test_engage_refused_in_the_control_mode_hands_over_and_says_what_to_set() -> None:
    """Found on a real ArduCopter SITL: another controller held GUIDED_NOGPS; the engage
    went PASSIVE ("refusing to engage") with no reason and nobody commanded the vehicle."""
    ctl = replace(OK, mode=ModeKind.CONTROL, mode_name="GUIDED_NOGPS", safe_mode="BRAKE")
    s, _ = run(MachineState(), ctl, 0.0, 1.0)
    d = advance(s, replace(ctl, t_s=1.0, engage_event=True), P)
    assert d.state.phase is Phase.FAILSAFE and d.request == "safe" and not d.send_setpoint
    why = d.transition.reason
    assert "already in GUIDED_NOGPS" in why and "daemon.takeover: true (--takeover)" in why
    assert "param1 = 1" in why and "handing the vehicle to BRAKE" in why
    s, ds = run(d.state, ctl, 1.02, 2.02)  # re-requested every 0.5 s while it stays
    assert sum(x.request == "safe" for x in ds) == 2
    s, ds = run(s, replace(OK, mode_name="BRAKE"), 2.02, 4.0)  # BRAKE shown: nothing more
    assert not any(x.request or x.send_setpoint for x in ds)


def test_takeover_engages_at_once_in_the_control_mode() -> None:
    ctl = replace(OK, mode=ModeKind.CONTROL, mode_name="OFFBOARD")
    s, _ = run(MachineState(), ctl, 0.0, 1.0)
    d = advance(s, replace(ctl, t_s=1.0, engage_event=True, takeover=True), P)
    assert d.state.phase is Phase.SERVO and d.init_law and d.run_law and d.send_setpoint
    assert "taking over OFFBOARD" in d.transition.reason and d.request is None
    # the take-over is for that engage only: a later engage (after a pilot take-over)
    # without it is refused again
    d = advance(d.state, replace(OK, t_s=1.02, mode=ModeKind.OTHER), P)
    assert d.state.phase is Phase.PASSIVE
    s, _ = run(d.state, replace(ctl, engage_event=True), 1.04, 1.2)
    assert s.phase is Phase.FAILSAFE and "take-over is not allowed" in s.cause


def test_engage_waits_with_its_reason_then_times_out_to_the_safe_mode() -> None:
    held = replace(OK, mode=ModeKind.HOLD, mode_name="GUIDED", prereq_ok=False,
                   prereq_detail="hover throttle not measured yet: 0.3 of 2 s collected")
    s, _ = run(MachineState(), held, 0.0, 0.5)
    s, ds = run(s, replace(held, engage_event=True), 0.5, 3.0)
    assert s.phase is Phase.WAIT_TARGET and s.engage_pending
    # at the engage, why it waits; then a notice when the reason's kind changes, not for
    # every figure in it
    s, ds2 = run(s, replace(held, prereq_detail="hover throttle not measured yet: 1.9 of "
                            "2 s collected"), 3.0, 4.0)
    s, ds3 = run(s, replace(held, prereq_detail="|delta1| = 2.69 already past "
                            "daemon.failsafe.delta1_max 2.5"), 4.0, 5.0)
    notes = [d.notice for d in ds + ds2 + ds3 if d.notice]
    assert notes == ["engage waits: hover throttle not measured yet: 0.3 of 2 s collected",
                     "engage waits: |delta1| = 2.69 already past daemon.failsafe."
                     "delta1_max 2.5"], notes
    assert not any(d.send_setpoint or d.request for d in ds + ds2 + ds3)
    # engage_timeout_s (10 s) after the engage: handed to the safe mode, saying why
    s, ds = run(s, replace(held, prereq_detail="|delta1| = 2.69 ..."), 5.0, 10.6)
    k = next(i for i, d in enumerate(ds) if d.state.phase is Phase.FAILSAFE)
    assert 5.0 + k * DT == pytest.approx(0.5 + P.engage_timeout_s, abs=DT + 1e-9)
    assert ds[k].request == "safe" and "engage timed out after 10.0 s" in s.cause
    assert "|delta1| = 2.69" in s.cause
    # retried while the vehicle stays in GUIDED; a pilot's LOITER is not fought
    s, ds = run(s, replace(held, mode=ModeKind.HOLD, mode_name="LOITER"), 10.6, 12.0)
    assert not any(d.request for d in ds)


def test_engage_from_a_pilot_mode_waits_and_never_touches_it() -> None:
    pilot = replace(OK, mode=ModeKind.OTHER, mode_name="STABILIZE",
                    hold_modes="LOITER, BRAKE, GUIDED, ALT_HOLD")
    s, ds = run(MachineState(), replace(pilot, engage_event=True), 0.0, 11.0)
    first = next(d.transition for d in ds if d.transition)
    assert first.dst is Phase.WAIT_TARGET and "vehicle in STABILIZE" in first.reason
    assert "LOITER, BRAKE, GUIDED, ALT_HOLD" in first.reason
    assert s.phase is Phase.FAILSAFE and "timed out" in s.cause
    assert not any(d.request or d.send_setpoint for d in ds)  # a pilot flies: no request


def test_control_mode_confirmed_by_command_ack() -> None:
    s, _ = run(MachineState(), OK, 0.0, 1.0)
    s, _ = run(s, replace(OK, engage_event=True), 1.0, 2.3)
    d = advance(s, replace(OK, t_s=2.3, mode=ModeKind.CONTROL, mode_by_ack=True), P)
    assert d.state.phase is Phase.SERVO and "by COMMAND_ACK" in d.transition.reason


def test_machine_params_are_validated() -> None:
    with pytest.raises(ValueError, match="prestream_s"):
        MachineParams(prestream_s=0.5)


# --- hover throttle ---------------------------------------------------------------

def test_hover_measured_from_applied_throttle_not_the_parameter() -> None:
    hp = HoverParams(duration_s=2.0)
    rng = np.random.default_rng(0)
    h = HoverEstimate()
    t = 0.0
    while not h.done(t, hp):
        h = h.add(t, 0.365 + 0.002 * rng.standard_normal(), 0.01, hp)
        t += 0.1
    assert h.throttle == pytest.approx(0.365, abs=0.002) and 2.0 <= t <= 2.2
    # an unusable sample (idle throttle: landed) restarts it
    h2 = h.add(t, 0.01, 0.0, hp)
    assert h2.n == 0 and not h2.done(t, hp)


def test_hover_tolerates_px4_sih_gyro_noise() -> None:
    """Real PX4 SIH hovering: |omega| median 0.10, p90 0.20 rad/s (lognormal with those
    quantiles here), ATTITUDE_TARGET at 20 Hz. The old average restarted on every sample
    above 0.2 rad/s (1 in 10) and never completed its 2 s; the window's median passes
    once it spans 2 s (+ one sample period)."""
    hp = HoverParams()
    rng = np.random.default_rng(1)
    from statistics import NormalDist

    # the lognormal's quantiles at 40 evenly spread levels, shuffled: 4 of them > 0.2
    z = [NormalDist().inv_cdf((k + 0.5) / 40) for k in range(40)]
    rates = rng.permutation(np.exp(np.log(0.10) + np.log(2.0) / 1.2816 * np.array(z)))
    h, t, above = HoverEstimate(), 10.0, 0
    while not h.done(t, hp):
        rate = float(rates[round((t - 10.0) / 0.05) % 40])
        above += rate > 0.2
        h = h.add(t, 0.493 + 0.004 * rng.standard_normal(), rate, hp)
        t += 0.05
        assert t < 13.0, h.problem(hp)
    assert t - 10.0 <= 2.1 + 1e-9 and above >= 3
    assert h.throttle == pytest.approx(0.493, abs=0.003)
    # one throttle outlier (a gust) does not move the median
    assert h.add(t, 0.8, 0.1, hp).throttle == pytest.approx(h.throttle, abs=0.001)


@pytest.mark.parametrize("rate,thr_step,why", [
    (0.5, 0.0, "median |omega| 0.50"),  # turning: median over the limit
    (0.05, 0.1, "spread"),  # climbing: the throttle steps by 0.1 mid-window
])
def test_hover_not_steady_is_not_measured_and_says_why(rate, thr_step, why) -> None:
    hp = HoverParams()
    h = HoverEstimate()
    for k in range(100):  # 5 s at 20 Hz
        t = 0.05 * k
        h = h.add(t, 0.4 + (thr_step if (k // 20) % 2 else 0.0), rate, hp)
        assert not h.done(t, hp)
    assert why in (h.problem(hp) or "")


# --- attitude history and tracking -------------------------------------------------

def test_attitude_slerp_at_capture_time() -> None:
    hist = AttitudeHistory(horizon_s=1.0)
    for k in range(101):  # yaw ramp 0.2 rad/s at 100 Hz
        hist.add(0.01 * k, euler_to_R_WB(0.0, 0.0, 0.2 * 0.01 * k))
    R = hist.at(0.5053)
    assert np.degrees(np.linalg.norm(log_so3(R.T @ euler_to_R_WB(0, 0, 0.2 * 0.5053)))) < 1e-6
    with pytest.raises(ValueError, match="older"):
        hist.at(-0.5)
    with pytest.raises(ValueError, match="past the newest"):
        hist.at(1.2)
    assert len(hist) <= 101 and hist.newest_t_s == pytest.approx(1.0)


def test_attitude_tracking_removes_drift_from_the_integral() -> None:
    # the vehicle lags the commanded roll rate by 10 %: the roll error the feedback leaves
    # after 5 s is < 1/10 of the open-loop drift
    k, dt, w = 2.0, 0.02, np.array([0.1, 0.0, 0.0])
    R_open = np.eye(3)
    R = np.eye(3)
    tr = AttitudeTracker.start(np.eye(3), 0.0, k)
    for i in range(1, 251):
        tr = tr.advance(i * dt, w, R)
        omega = w + tr.correction()
        R = R @ exp_so3(0.9 * omega * dt)
        R_open = R_open @ exp_so3(0.9 * w * dt)
    R_int = exp_so3(w * 5.0)
    e_open = np.linalg.norm(log_so3(R_open.T @ R_int))
    e_fb = np.linalg.norm(log_so3(R.T @ R_int))
    assert e_open == pytest.approx(0.05, rel=0.01)
    assert e_fb < 0.1 * e_open


def _fly_rate_bias(k: float, ki: float, bias_B_rad_s: np.ndarray, t_end_s: float,
                   dt: float = 0.02) -> float:
    """Hover (zero rate command) on a rate loop that flies ``bias`` off the rates sent;
    the roll/pitch error of the truth from the integral (here: level) at ``t_end_s``."""
    R = np.eye(3)
    tr = AttitudeTracker.start(np.eye(3), 0.0, k, ki)
    for i in range(1, round(t_end_s / dt) + 1):
        tr = tr.advance(i * dt, np.zeros(3), R)
        R = R @ exp_so3((tr.correction() + bias_B_rad_s) * dt)
    return float(np.linalg.norm(log_so3(R)[:2]))


@pytest.mark.parametrize("bias", [(0.02, 0.0, 0.0), (0.0, -0.015, 0.0), (0.01, 0.01, 0.0)])
def test_tracking_integral_removes_the_rate_loops_steady_tilt(bias) -> None:
    # SIH's rate loop flies ~0.01-0.02 rad/s off the rates sent (docs/sitl.md): the
    # proportional term alone leaves the tilt |b| / k (to 1 %: the loop has settled after
    # 10 s, 50 time constants); with the integral (k_i = 5 1/s^2, slowest pole 1.38 1/s)
    # it decays as exp(-1.38 t), below 1e-6 rad after 10 s (1e-4 of |b| / k)
    b = np.array(bias)
    e_p = _fly_rate_bias(5.0, 0.0, b, 10.0)
    assert e_p == pytest.approx(np.linalg.norm(b) / 5.0, rel=0.01)
    assert _fly_rate_bias(5.0, 5.0, b, 10.0) < 1e-6


def test_tracking_integral_is_bounded() -> None:
    # a bias beyond the integral's limit (0.05 rad/s): the integral saturates and the
    # proportional term takes the rest, (0.2 - 0.05) / 5 = 0.03 rad (to 1 %: settled);
    # unbounded, the integral would take it all (error ~0)
    e = _fly_rate_bias(5.0, 5.0, np.array([0.2, 0.0, 0.0]), 20.0)
    assert e == pytest.approx(0.03, rel=0.01)


def test_rc_switch_engages_only_on_an_edge_after_start() -> None:
    from companion.daemon.states import RcSwitch

    sw = RcSwitch(1700)
    events = []
    for pwm in [1900, 1900, 0, 1900, 1100, 1100, 1900, 1900, 1500, 1750]:
        sw, ev = sw.update(pwm)
        events.append(ev)
    # high at start (restart with the switch on): nothing; the first low -> high: one
    # event; holding high: nothing; the next low -> high: one more
    assert events == [False, False, False, False, False, False, True, False, False, True]


def test_frame_waits_for_the_attitude_that_covers_its_capture_time() -> None:
    from companion.daemon.framesync import FrameSync
    from companion.daemon.measure import Measurement
    from companion.link.clock import ClockMap

    hist = AttitudeHistory()
    for k in range(50):  # attitude up to t = 0.49 s
        hist.add(0.01 * k, euler_to_R_WB(0.0, 0.0, 0.1 * k * 0.01))
    clock = ClockMap().add(100.0, 0.49)
    sync = FrameSync(hist, use_source_stamps=True, latency_s=0.03)
    p = np.tile([1.0, 0.0, 0.0], (4, 1))
    sync.add(Measurement(7, 520_000, 100.0, p, "", 0.001), clock)  # captured at 0.52 s
    assert sync.latest is None  # newer than the attitude: waits
    for k in range(50, 54):
        hist.add(0.01 * k, euler_to_R_WB(0.0, 0.0, 0.1 * k * 0.01))
    assert sync.resolve() is None
    f = sync.latest
    assert f is not None and f.t_cap_s == pytest.approx(0.52) and sync.fresh
    assert np.arctan2(f.R_WB_cap[1, 0], f.R_WB_cap[0, 0]) == pytest.approx(0.052, abs=1e-9)
    # no header: receive time through the clock map, minus the configured latency
    sync2 = FrameSync(hist, use_source_stamps=True, latency_s=0.03)
    sync2.add(Measurement(8, None, 100.0, p, "", 0.001), clock)
    assert sync2.latest is not None and sync2.latest.t_cap_s == pytest.approx(0.46)
    # a frame without the whole target is "not seen", never a guess
    assert sync2.add(Measurement(9, None, 100.0, None, "found 3 marks", 0.0), clock) == \
        "target not seen: found 3 marks"
    assert sync2.latest.seq == 8


@pytest.mark.parametrize("lag_s", [0.0, 0.03, 0.05, 0.15, 0.3])
def test_frames_pair_with_the_attitude_whatever_its_lag(lag_s: float) -> None:
    """Found by the fault matrix (50 / 150 ms of link latency failed safe): frames at 30
    fps (headers) and ATTITUDE at 100 Hz arriving ``lag_s`` late. With one pending slot a
    lag over a frame period matched no frame at all; the queue pairs every frame (but the
    one that has no attitude yet at the end), each with the attitude at its capture."""
    from companion.daemon.framesync import FrameSync
    from companion.daemon.measure import Measurement
    from companion.link.clock import ClockMap

    hist = AttitudeHistory()
    sync = FrameSync(hist, use_source_stamps=True, latency_s=0.03)
    clock = ClockMap().add(100.0, 0.0)
    p = np.tile([1.0, 0.0, 0.0], (4, 1))
    paired, n_frames = [], 0
    t_frame, k_att = 0.2, 0
    for step in range(2000):  # 1 ms of wall time each, camera and attitude as they arrive
        now = step * 1e-3
        while 0.01 * k_att + lag_s <= now:  # ATTITUDE k arrives lag_s after its stamp
            hist.add(0.01 * k_att, euler_to_R_WB(0.0, 0.0, 0.5 * 0.01 * k_att))
            k_att += 1
            sync.resolve()
        if now >= t_frame + 0.005:  # a frame arrives 5 ms after capture
            n_frames += 1
            sync.add(Measurement(n_frames, round(t_frame * 1e6), 100.0 + now, p, "", 0.0),
                     clock)
            t_frame += 1 / 30
        if sync.fresh and sync.latest is not None:
            paired.append(sync.latest)
            sync.fresh = False
    assert len(paired) >= n_frames - 1 - int(lag_s * 30)
    for f in paired:  # yaw = 0.5 rad/s x capture time: slerp at the right instant
        assert np.arctan2(f.R_WB_cap[1, 0], f.R_WB_cap[0, 0]) == \
            pytest.approx(0.5 * f.t_cap_s, abs=1e-9)


def test_failsafe_hands_over_again_from_a_mode_that_descends_unattended():
    """After a link outage PX4 may have switched to its own offboard-loss action (Position,
    COM_OBL_RC_ACT 0), which without RC descends and lands: once the link is back the
    FAILSAFE phase requests the safe mode again (every safe_retry_s). The same mode with
    nothing descending (a pilot with RC) is left alone."""
    p = MachineParams()
    s = MachineState(phase=Phase.FAILSAFE, from_mode="OFFBOARD")
    base = dict(link_ok=True, attitude_ok=True, armed=True, mode=ModeKind.OTHER,
                target_age_s=None, prereq_ok=False, mode_name="POSCTL")
    why = "POSCTL follows the throttle stick and there is no RC: it descends"
    d = advance(s, Inputs(10.0, **base, unattended=why), p)
    assert d.request == "safe"
    d2 = advance(d.state, Inputs(10.0 + p.safe_retry_s / 2, **base, unattended=why), p)
    assert d2.request is None  # not faster than safe_retry_s
    d3 = advance(d2.state, Inputs(10.0 + p.safe_retry_s, **base, unattended=why), p)
    assert d3.request == "safe"
    assert advance(s, Inputs(10.0, **base), p).request is None  # a pilot's POSCTL (RC present)
    assert advance(s, Inputs(10.0, **{**base, "link_ok": False}, unattended=why), p).request \
        is None  # nothing is sent into a dead link
