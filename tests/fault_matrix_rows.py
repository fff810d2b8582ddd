"""The fault matrix's rows as data (run by :mod:`tests.fault_matrix`).

Each :class:`Row` is one scripted fault (emulator :class:`sim_bridge.faults.FaultEvent`
s, or a process restart) flown in the loopback (real ``sim-bridge serve`` + ``companion
run --engage``, real time) and one :class:`Expect`: the outcome and its bounds, all of
them asserted. Times are the autopilot's clock (the emulator's simulated time); the
daemon servos from t ~ 5.2 s and reaches the desired pose (error < 0.10 m) at t ~ 22 s in
the fault-free flight, so the onsets are: ``EARLY`` (persistent faults: they act on the
whole approach), ``MID`` (failsafe rows: mid-approach, the vehicle moving at ~0.15 m/s)
and ``LATE`` (transients after convergence: the excursion from the desired pose is
measured).

Every flight uses the harness's ``link.attitude_stale_s = 0.8`` (STALE_SET, for the
loaded test machine; the product default is 0.2 s) and otherwise the product's daemon
settings: ``link.heartbeat_timeout_s`` 3 s, ``link.attitude_rate_min_ratio`` 0.8 of
100 Hz over the last second, ``daemon.machine.target_lost_max_s`` 0.5 s.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim_bridge.faults import FaultEvent

EARLY, MID, LATE = 8.0, 14.0, 26.0
CONVERGE, FAILSAFE, PASSIVE = "converge", "failsafe", "passive"
DAEMON_RESTART, AUTOPILOT_RESTART = "daemon_restart", "autopilot_restart"


@dataclass(frozen=True)
class Expect:
    """The asserted outcome. ``converge``: no failsafe, the final error (max over the
    last 2 s of servoing) <= ``final_err_m``, within 0.15 m after at most ``settle_s`` of
    servoing, and (LATE faults) the error after the onset <= ``excursion_m``.
    ``failsafe`` / ``passive``: that transition (reason containing ``cause``) at most
    ``react_s`` after the onset, no SET_ATTITUDE_TARGET after it, the vehicle held (the
    ``hold``) at most ``hold_s`` after the transition and never again under the law, and
    the position excursion from the onset position <= ``excursion_m``.
    ``daemon_restart``: the restarted daemon comes up passive (no setpoint) and the
    vehicle is held ``hold_s`` after the kill. ``autopilot_restart``: the daemon fails
    safe within ``react_s`` of the emulator stopping, and nothing engages the rebooted
    autopilot (no setpoint accepted, never in the control mode)."""

    kind: str
    final_err_m: float | None = None
    settle_s: float | None = None
    excursion_m: float | None = None
    react_s: float | None = None
    cause: str = ""
    hold: str = "safe"  # safe: the flavour's safe mode; level: no companion setpoint
    # applied (ArduPilot's GUID_TIMEOUT); pilot: the pilot's mode (pilot_mode rows)
    hold_s: float | None = None
    excursion_window_s: float | None = None  # measure the excursion this long after the
    # onset (None: to the end of the flight)
    path_dev_m: float | None = None  # converge from the start: the largest distance from
    # the straight line engage position -> xi* (fault-free flight: 0.88 m)

    def text(self) -> str:
        if self.kind == CONVERGE:
            s = f"converges: final <= {self.final_err_m:.2f} m"
            if self.settle_s is not None:
                s += f", < 0.15 m within {self.settle_s:g} s of servo"
            if self.path_dev_m is not None:
                s += f", path <= {self.path_dev_m:g} m off the straight line"
            if self.excursion_m is not None:
                s += f", error after onset <= {self.excursion_m:.2f} m"
            return s + ", no failsafe"
        if self.kind in (FAILSAFE, PASSIVE):
            what = "FAILSAFE" if self.kind == FAILSAFE else "PASSIVE"
            return (f"{what} ({self.cause}) <= {self.react_s:g} s after onset, 0 setpoints "
                    f"after, {self._hold()} <= {self.hold_s:g} s after, excursion <= "
                    f"{self.excursion_m:.2f} m")
        if self.kind == DAEMON_RESTART:
            win = "" if self.excursion_window_s is None else \
                f" (over {self.excursion_window_s:g} s)"
            return (f"restarted daemon (same --engage) passive, 0 setpoints; "
                    f"{self._hold()} <= {self.hold_s:g} s after the kill; excursion <= "
                    f"{self.excursion_m:.2f} m{win}")
        return (f"FAILSAFE <= {self.react_s:g} s after the stop, 0 setpoints after; the "
                "rebooted autopilot never engaged (daemon restarted with --engage "
                "if it exited)")

    def _hold(self) -> str:
        return {"safe": "safe mode", "level": "no setpoint applied (levelled)",
                "pilot": "pilot's mode"}[self.hold]


@dataclass(frozen=True)
class Row:
    name: str
    flavour: str  # px4 | ardupilot
    faults: tuple[FaultEvent, ...]
    expect: Expect
    servo_s: float = 30.0  # --duration (the flight ends earlier after a failsafe)
    t_event_s: float = MID  # restart rows: the kill / stop time
    linger_s: float = 3.0  # wall seconds after a FAILSAFE / PASSIVE before stopping
    daemon_set: tuple[str, ...] = ()
    ci: bool = False  # also in tests/test_fault_matrix.py
    note: str = ""

    @property
    def onset_s(self) -> float:
        return self.faults[0].start_s if self.faults else self.t_event_s

    def fault_text(self) -> str:
        if self.expect.kind == DAEMON_RESTART:
            return f"SIGKILL the daemon at t={self.t_event_s:g} s, restart it"
        if self.expect.kind == AUTOPILOT_RESTART:
            return f"stop `sim-bridge serve` at t={self.t_event_s:g} s, restart it"
        return "; ".join(_event_text(e) for e in self.faults)


def _event_text(e: FaultEvent) -> str:
    span = f"t={e.start_s:g}" + (f"-{e.end_s:g} s" if e.end_s != float("inf") else
                                 " s" if e.kind == "pilot_mode" else " s on")
    par = {"link_loss": f" {100 * e.probability:g} % {e.direction}",
           "link_latency": f" {1e3 * e.latency_s:g} ms {e.direction}",
           "link_outage": f" {e.direction}", "camera_freeze": f" stamps={e.stamps}",
           "occlusion": f" marks {list(e.marks)}", "gyro_bias": f" {list(e.bias_B_rad_s)} rad/s",
           "thrust_scale": f" x{e.scale:g}", "wind_gust": f" {list(e.W_m_s)} m/s ramp "
           f"{e.ramp_s:g} s", "pilot_mode": f" {e.mode}"}.get(e.kind, "")
    return f"`{e.kind}`{par} {span}"


def _fs(cause: str, react_s: float, excursion_m: float, hold_s: float,
        hold: str = "safe") -> Expect:
    return Expect(FAILSAFE, react_s=react_s, cause=cause, excursion_m=excursion_m,
                  hold_s=hold_s, hold=hold)


def _conv(final_m: float = 0.10, settle_s: float | None = 22.0,
          excursion_m: float | None = None) -> Expect:
    """Converge; faults acting on the approach (``settle_s`` given) also keep the path
    within 1.2 m of the straight line (0.88 m without a fault)."""
    return Expect(CONVERGE, final_err_m=final_m, settle_s=settle_s, excursion_m=excursion_m,
                  path_dev_m=1.2 if settle_s is not None else None)


F = FaultEvent
STALE = "attitude stream stale"
LOST = "target lost"
GUST = (0.0, 3.0, 0.0)  # east, across the line of sight

ROWS: tuple[Row, ...] = (
    # --- link ------------------------------------------------------------------------
    Row("link outage 0.3 s", "px4", (F("link_outage", MID, MID + 0.3),),
        _fs(STALE, 0.40, 0.30, 1.3), note="the 0.8 s stale limit is not reached, but "
        "the rate monitor (>= 80 Hz over the last 1 s) trips when the stream resumes: a "
        "gap > ~0.2 s fails safe either way (product default 0.2 s: the stale limit)"),
    Row("link outage 1.5 s", "px4", (F("link_outage", MID, MID + 1.5),),
        _fs(STALE, 0.90, 0.30, 0.4), note="PX4 holds on its own after COM_OF_LOSS_T 1 s"),
    Row("link outage 5 s", "px4", (F("link_outage", MID, MID + 5.0),),
        _fs(STALE, 0.90, 0.30, 0.4), linger_s=7.0,
        note="heartbeat also lost (3 s); the link returns at +5 s: no re-engage"),
    Row("link outage 1.5 s", "ardupilot", (F("link_outage", MID, MID + 1.5),),
        _fs(STALE, 0.90, 0.60, 1.5), note="no offboard-loss mode change on ArduPilot: "
        "BRAKE requested when the link returns"),
    Row("packet loss 10 %", "px4", (F("link_loss", EARLY, probability=0.1),), _conv()),
    Row("packet loss 30 %", "px4", (F("link_loss", MID, probability=0.3),),
        _fs(STALE, 1.5, 0.30, 1.3), ci=True,
        note="ATTITUDE at ~70 Hz < 80 % of 100 Hz: the rate monitor"),
    Row("packet loss 50 %", "px4", (F("link_loss", MID, probability=0.5),),
        _fs(STALE, 1.0, 0.30, 1.3)),
    Row("latency 20 ms", "px4", (F("link_latency", EARLY, latency_s=0.02),), _conv()),
    Row("latency 50 ms", "px4", (F("link_latency", EARLY, latency_s=0.05),), _conv()),
    Row("latency 150 ms", "px4", (F("link_latency", EARLY, latency_s=0.15),), _conv()),
    # --- camera ----------------------------------------------------------------------
    Row("camera freeze 0.5 s (re-stamped)", "px4", (F("camera_freeze", LATE, LATE + 0.5),),
        _conv(settle_s=None, excursion_m=0.15), servo_s=34.0,
        note="not detected: new seq / time on the old image; the law flies on it"),
    Row("camera freeze 2 s (re-stamped)", "px4", (F("camera_freeze", LATE, LATE + 2.0),),
        _conv(settle_s=None, excursion_m=0.20), servo_s=34.0, note="not detected"),
    Row("camera freeze 0.5 s (stamps stuck)", "px4",
        (F("camera_freeze", LATE, LATE + 0.5, stamps="repeat"),),
        _fs(LOST, 0.56, 0.20, 0.5), servo_s=34.0,
        note="X-Timestamp-Us repeats: the frame age grows past target_lost_max_s 0.5 s"),
    Row("camera freeze 2 s (stamps stuck)", "px4",
        (F("camera_freeze", MID, MID + 2.0, stamps="repeat"),), _fs(LOST, 0.56, 0.30, 0.5),
        ci=True),
    Row("one mark occluded", "px4", (F("occlusion", MID, marks=(0,)),),
        _fs(LOST, 0.56, 0.30, 0.5)),
    Row("target out of view", "px4", (F("out_of_view", MID),), _fs(LOST, 0.56, 0.30, 0.5)),
    Row("target out of view", "ardupilot", (F("out_of_view", MID),),
        _fs(LOST, 0.56, 0.60, 0.5)),
    # --- vehicle, sensors, wind ------------------------------------------------------
    Row("wind gust 3 m/s", "px4", (F("wind_gust", LATE, LATE + 6.0, W_m_s=GUST, ramp_s=1.0),),
        _conv(settle_s=None, excursion_m=0.90), servo_s=46.0),
    Row("wind gust 3 m/s", "ardupilot",
        (F("wind_gust", LATE, LATE + 6.0, W_m_s=GUST, ramp_s=1.0),),
        _conv(settle_s=None, excursion_m=0.90), servo_s=46.0),
    # thrust off by +-20 %: the true thrust scaled from t = 0. The product measures the
    # hover throttle while the autopilot holds (link.hover_throttle: measure) ...
    Row("thrust scale +20 % (hover measured)", "px4", (F("thrust_scale", 0.0, scale=1.2),),
        _conv()),
    Row("thrust scale -20 % (hover measured)", "px4", (F("thrust_scale", 0.0, scale=0.8),),
        _conv()),
    Row("thrust scale -20 % (hover measured)", "ardupilot",
        (F("thrust_scale", 0.0, scale=0.8),), _conv()),
    # ... without the measurement (the unscaled hover throttle, 0.365, given as a value) the
    # law's adaptation alone has to absorb the 20 % thrust-model error, and cannot: the
    # observer's force estimate (bandwidth 1 rad/s) is slower than the vehicle leaves the
    # image. Expected, measured and bounded: the target-lost failsafe (a limitation of the
    # law, see docs/reliability.md; why the product measures the hover throttle)
    Row("thrust model +20 % (not measured)", "px4", (F("thrust_scale", 0.0, scale=1.2),),
        _fs(LOST, 6.0, 2.0, 1.3),
        daemon_set=("link.hover_throttle=value", "link.hover_throttle_value=0.365"),
        note="limitation: climbs 2 m/s^2 on the hover throttle already while pre-streaming "
        "(1.2 s) until the target leaves the image"),
    Row("thrust model -20 % (not measured)", "px4", (F("thrust_scale", 0.0, scale=0.8),),
        _fs(LOST, 6.5, 4.0, 1.3),
        daemon_set=("link.hover_throttle=value", "link.hover_throttle_value=0.365"),
        note="limitation and hazard: sinks ~3.6 m (from 4 m up) before and after the "
        "target leaves the image; the reason the product measures the hover throttle"),
    Row("thrust step -20 % (after convergence)", "px4", (F("thrust_scale", LATE, scale=0.8),),
        _fs(LOST, 2.5, 3.0, 1.3), servo_s=40.0,
        note="limitation: a sudden loss (battery sag, payload) sinks the vehicle before "
        "the adaptation catches it; the target leaves the image first (excursion 1.45 and "
        "2.23 m in two runs, the autopilot's Hold recovering from the loss included)"),
    Row("gyro bias 0.02 rad/s", "px4",
        (F("gyro_bias", EARLY, bias_B_rad_s=(0.02, 0.02, 0.02)),), _conv()),
    # --- processes and the pilot -------------------------------------------------------
    Row("autopilot reboot (emulator restarted)", "px4", (),
        Expect(AUTOPILOT_RESTART, react_s=0.9)),
    Row("daemon SIGKILL and restart", "px4", (),
        Expect(DAEMON_RESTART, hold_s=1.2, excursion_m=0.50),
        note="PX4 holds after COM_OF_LOSS_T 1 s"),
    Row("daemon SIGKILL and restart", "ardupilot", (),
        Expect(DAEMON_RESTART, hold="level", hold_s=3.2, excursion_m=1.0,
               excursion_window_s=4.0),
        note="GUID_TIMEOUT 3 s: levelled, altitude held, still GUIDED_NOGPS; the "
        "restarted daemon, finding the session marker, requests BRAKE for the orphaned "
        "mode"),
    Row("pilot mode switch", "px4", (F("pilot_mode", MID, mode="POSCTL"),),
        Expect(PASSIVE, react_s=1.1, cause="left the control mode", excursion_m=0.30,
               hold="pilot", hold_s=0.05)),
    Row("pilot mode switch", "ardupilot", (F("pilot_mode", MID, mode="ALT_HOLD"),),
        Expect(PASSIVE, react_s=1.1, cause="left the control mode", excursion_m=0.60,
               hold="pilot", hold_s=0.05)),
)
