"""The fault matrix's rows as data (run by :mod:`tests.fault_matrix`).

Each :class:`Row` is one scripted fault (emulator :class:`sim_bridge.faults.FaultEvent`
s, a process restart, or the daemon starved of CPU) flown in the loopback (real
``sim-bridge serve`` + ``companion run --engage``) and one :class:`Expect`: the outcome
and its bounds, all of them asserted. Times are the autopilot's clock (the emulator's
simulated time); the daemon servos from t ~ 5.2 s and reaches the desired pose at
t ~ 22 s in the fault-free flight, so the onsets are: ``EARLY`` (persistent faults: they
act on the whole approach), ``MID`` (failsafe rows: mid-approach, the vehicle moving at
~0.15 m/s) and ``LATE`` (transients after convergence).

Every flight runs the product's daemon settings unchanged (``configs/daemon/
emulator_*.yaml``: ``link.attitude_stale_s`` 0.2 s, ``link.heartbeat_timeout_s`` 3 s,
``link.attitude_rate_min_ratio`` 0.8 of 100 Hz over the last second,
``daemon.machine.target_lost_max_s`` 0.5 s); a row's ``daemon_set`` is the setting under
test (the hover throttle given as a value), never a tolerance for the test machine.

The requirement
---------------
The bounds below are what a drone engineer integrating the product can accept, written
before the matrix was flown at these settings; every row's bounds are built from them
(:func:`_conv`, :func:`_fs`, ...), none from a measured value. A row whose measurement
exceeds them is reported as a **known hazard** with its figures (docs/fault_matrix.md),
never re-bounded.

* At the goal (``GOAL_M``): |xi - xi*| <= 0.10 m over the last 2 s of servoing: the
  product's stated accuracy for the 2.7 m approach of the built-in scenario.
* Approach time (``APPROACH_S``): within 0.15 m of the goal after at most 22 s of
  servoing (2.7 m at >= 0.12 m/s average): slower, an operator would abort.
* Corridor (``CORRIDOR_M``): the approach stays within 1.2 m of the straight line
  engage position -> goal: the free space an operator must clear around the line.
* Degraded inputs within the product's operating envelope (packet loss 10 %, link
  latency up to 150 ms, camera latency jitter 0-200 ms, the camera's frame rate
  halved, gyro bias 0.02 rad/s, thrust +-20 % with the hover throttle measured, a
  3 m/s gust) and a loaded board (the daemon losing 30 % of its CPU in 60 ms
  stalls, each shorter than every monitor limit): the three above, no failsafe.
* Undetected sensing transient (``SENSE_TRANSIENT_M``): a camera hiccup the daemon does
  not detect keeps the vehicle within 0.15 m of the goal (the approach's own "arrived"
  tolerance): an undetected fault must not be visible in the flight.
* Gust (``GUST_M``): a 3 m/s gust for 6 s moves the vehicle at most 1.0 m from the goal:
  the clearance from obstacles users are asked to keep.
* Failsafe reaction (``DETECT_SLACK_S``): a monitor trips at most 0.1 s after its
  configured limit is exceeded (3 camera frames, 10 attitude samples: the limit is the
  user's, the daemon may only add its loop latency): attitude stale 0.2 s -> 0.3 s,
  target lost 0.5 s -> 0.6 s, the attitude-rate monitor (1 s window) -> 1.1 s, the
  pilot's mode switch (seen in the 1 Hz HEARTBEAT) -> 1.1 s, the sink monitor (a
  20 % thrust loss over its 0.2 s window; added with the monitor) -> 0.3 s.
* Hand-over (``HANDOVER_S``): the vehicle is in the safe mode at most 0.5 s after the
  daemon could reach the autopilot (mode change, its ACK and the mode report): for a
  monitored fault ``react + 0.5 s`` after the onset; with the link down, the autopilot's
  own timeout: PX4 ``COM_OF_LOSS_T`` 1 s + 0.5 s, ArduPilot (no offboard-loss mode
  change) the link's return + 0.5 s, a SIGKILLed daemon on ArduPilot ``GUID_TIMEOUT``
  3 s + 0.5 s (levelled, altitude held). Measured from the onset: the time the vehicle
  flies unattended.
* Failsafe excursion (``FS_EXCURSION_M``): from the onset to the end of the flight the
  vehicle moves at most 0.5 m: half the 1 m clearance (the other half is the hold's own
  position error on a real vehicle).
* Height (``FS_SINK_M``): a failsafe or a hand-over loses at most 0.3 m of height below
  the lowest height the flight intended (the onset's height; for a fault acting before
  the approach, the goal's, 3 m up): "a vehicle never descends because of us", with an
  altitude hold's usual +-0.3 m.
* Process faults: a restarted daemon never commands (0 setpoints), a rebooted autopilot
  is never engaged by the daemon (0 setpoints accepted, never in the control mode).

"""

from __future__ import annotations

from dataclasses import dataclass

from sim_bridge.faults import FaultEvent

EARLY, MID, LATE = 8.0, 14.0, 26.0
CONVERGE, FAILSAFE, PASSIVE = "converge", "failsafe", "passive"
DAEMON_RESTART, AUTOPILOT_RESTART = "daemon_restart", "autopilot_restart"

# --- the requirement (module docstring; written before the run) ------------------------
GOAL_M = 0.10
APPROACH_S = 22.0
CORRIDOR_M = 1.2
SENSE_TRANSIENT_M = 0.15
GUST_M = 1.0
DETECT_SLACK_S = 0.1
HANDOVER_S = 0.5
FS_EXCURSION_M = 0.5
FS_SINK_M = 0.3
# the product's limits the reaction bounds are built on (configs/daemon/emulator_*.yaml,
# configs/emulator/*_sitl.yaml): not tuned here
ATTITUDE_STALE_S = 0.2
TARGET_LOST_S = 0.5
RATE_WINDOW_S = 1.0
HEARTBEAT_PERIOD_S = 1.0
PX4_OF_LOSS_S = 1.0  # COM_OF_LOSS_T
AP_GUID_TIMEOUT_S = 3.0  # GUID_TIMEOUT
SINK_WINDOW_S = 0.2  # daemon.sink.window_s (companion.daemon.sink)


@dataclass(frozen=True)
class Expect:
    """The asserted outcome. ``converge``: no failsafe, the final error (max over the
    last 2 s of servoing) <= ``final_err_m``, within 0.15 m after at most ``settle_s`` of
    servoing, the path within ``path_dev_m`` of the straight line, (LATE faults) the
    error after the onset <= ``excursion_m``, and the height lost (as a failsafe's,
    below) <= ``sink_m``.
    ``failsafe`` / ``passive``: that transition (reason containing ``cause``) at most
    ``react_s`` after the onset (None: the fault has no instant its monitor could see, as
    a thrust error: not bounded, and the hold is timed from the transition), no
    SET_ATTITUDE_TARGET after it, the vehicle held (the ``hold``) from at most ``hold_s``
    after the onset to the end, the position excursion from the onset position (from the
    transition for a fault acting before the approach) <= ``excursion_m`` and the height
    lost (below the onset's height; for a fault before the approach, the goal's) <=
    ``sink_m``.
    ``daemon_restart``: the restarted daemon comes up passive (no setpoint), the vehicle
    held ``hold_s`` after the kill, excursion and height as a failsafe.
    ``autopilot_restart``: the daemon fails safe within ``react_s`` of the emulator
    stopping, and nothing engages the rebooted autopilot."""

    kind: str
    final_err_m: float | None = None
    settle_s: float | None = None
    excursion_m: float | None = None
    react_s: float | None = None
    cause: str = ""
    hold: str = "safe"  # safe: the flavour's safe mode; level: no companion setpoint
    # applied (ArduPilot's GUID_TIMEOUT); pilot: the pilot's mode (pilot_mode rows)
    hold_s: float | None = None
    sink_m: float | None = None
    path_dev_m: float | None = None  # converge from the start: the largest distance from
    # the straight line engage position -> xi*

    def text(self) -> str:
        if self.kind == CONVERGE:
            s = f"converges: final <= {self.final_err_m:.2f} m"
            if self.settle_s is not None:
                s += f", < 0.15 m within {self.settle_s:g} s of servo"
            if self.path_dev_m is not None:
                s += f", path <= {self.path_dev_m:g} m off the straight line"
            if self.excursion_m is not None:
                s += f", error after onset <= {self.excursion_m:.2f} m"
            if self.sink_m is not None:
                s += f", height lost <= {self.sink_m:.2f} m"
            return s + ", no failsafe"
        if self.kind == AUTOPILOT_RESTART:
            return (f"FAILSAFE <= {self.react_s:g} s after the stop, 0 setpoints after; "
                    "the rebooted autopilot never engaged (daemon restarted with --engage "
                    "if it exited)")
        ref = "the failsafe" if self.kind == FAILSAFE and self.react_s is None else \
            "the kill" if self.kind == DAEMON_RESTART else "the onset"
        tail = (f"{self._hold()} <= {self.hold_s:g} s after {ref}, excursion <= "
                f"{self.excursion_m:.2f} m, height lost <= {self.sink_m:.2f} m")
        if self.kind in (FAILSAFE, PASSIVE):
            what = "FAILSAFE" if self.kind == FAILSAFE else "PASSIVE"
            react = "" if self.react_s is None else f" <= {self.react_s:g} s after onset"
            return f"{what} ({self.cause}){react}, 0 setpoints after, {tail}"
        return f"restarted daemon (same --engage) passive, 0 setpoints; {tail}"

    def _hold(self) -> str:
        return {"safe": "safe mode", "level": "no setpoint applied (levelled)",
                "pilot": "pilot's mode"}[self.hold]


@dataclass(frozen=True)
class Starve:
    """CPU starvation of the daemon: SIGSTOP for ``stop_s`` of every ``period_s`` of wall
    time, SIGCONT between, from its start to its end (a board loaded from boot)."""

    stop_s: float
    period_s: float

    def text(self) -> str:
        return (f"daemon SIGSTOPped {1e3 * self.stop_s:g} ms of every "
                f"{1e3 * self.period_s:g} ms (wall; {100 * self.stop_s / self.period_s:g} % "
                "of the CPU time taken), SIGCONT between")


@dataclass(frozen=True)
class Row:
    name: str
    flavour: str  # px4 | ardupilot
    faults: tuple[FaultEvent, ...]
    expect: Expect
    servo_s: float = 30.0  # --duration (the flight ends earlier after a failsafe)
    t_event_s: float = MID  # restart rows: the kill / stop time
    linger_s: float = 3.0  # simulated seconds after a FAILSAFE / PASSIVE before stopping
    daemon_set: tuple[str, ...] = ()  # the setting under test (never a test tolerance)
    starve: Starve | None = None  # CPU starvation of the daemon (real time only)
    ci: bool = False  # also in tests/test_fault_matrix.py
    note: str = ""

    @property
    def onset_s(self) -> float:
        return self.faults[0].start_s if self.faults else self.t_event_s

    @property
    def realtime(self) -> bool:
        """Flown in real time even when the matrix flies lockstep: the starvation is in
        wall time (in lockstep the emulator would wait for the stopped daemon), and a
        restart row's SIGKILL / emulator stop is a wall-clock act on a process (in
        lockstep simulated time would stop with the killed daemon)."""
        return self.starve is not None or self.expect.kind in (DAEMON_RESTART,
                                                               AUTOPILOT_RESTART)

    def fault_text(self) -> str:
        if self.expect.kind == DAEMON_RESTART:
            return f"SIGKILL the daemon at t={self.t_event_s:g} s, restart it"
        if self.expect.kind == AUTOPILOT_RESTART:
            return f"stop `sim-bridge serve` at t={self.t_event_s:g} s, restart it"
        if self.starve is not None:
            return self.starve.text()
        return "; ".join(_event_text(e) for e in self.faults)


def _event_text(e: FaultEvent) -> str:
    span = f"t={e.start_s:g}" + (f"-{e.end_s:g} s" if e.end_s != float("inf") else
                                 " s" if e.kind == "pilot_mode" else " s on")
    par = {"link_loss": f" {100 * e.probability:g} % {e.direction}",
           "link_latency": f" {1e3 * e.latency_s:g} ms {e.direction}",
           "link_outage": f" {e.direction}", "camera_freeze": f" stamps={e.stamps}",
           "occlusion": f" marks {list(e.marks)}", "gyro_bias": f" {list(e.bias_B_rad_s)} rad/s",
           "thrust_scale": f" x{e.scale:g}", "wind_gust": f" {list(e.W_m_s)} m/s ramp "
           f"{e.ramp_s:g} s", "pilot_mode": f" {e.mode}",
           "camera_jitter": f" 0-{1e3 * e.jitter_s:g} ms",
           "camera_rate": f" x{e.rate_scale:g}"}.get(e.kind, "")
    return f"`{e.kind}`{par} {span}"


def _fs(cause: str, react_s: float | None, hold_s: float, hold: str = "safe") -> Expect:
    """Fail safe: the reaction and the hand-over as given (built from the requirement),
    excursion and height from the requirement."""
    return Expect(FAILSAFE, react_s=react_s, cause=cause, excursion_m=FS_EXCURSION_M,
                  hold_s=hold_s, hold=hold, sink_m=FS_SINK_M)


def _conv(settle: bool = True, excursion_m: float | None = None,
          sink_m: float | None = None) -> Expect:
    """Converge at the goal; a fault acting on the approach (``settle``) also within the
    approach time and the corridor; ``sink_m``: the height lost bounded as a failsafe's."""
    return Expect(CONVERGE, final_err_m=GOAL_M, settle_s=APPROACH_S if settle else None,
                  excursion_m=excursion_m, path_dev_m=CORRIDOR_M if settle else None,
                  sink_m=sink_m)


F = FaultEvent
STALE = "attitude stream stale"
LOST = "target lost"
GUST = (0.0, 3.0, 0.0)  # east, across the line of sight
R_STALE = ATTITUDE_STALE_S + DETECT_SLACK_S  # 0.3 s
R_LOST = TARGET_LOST_S + DETECT_SLACK_S  # 0.6 s
R_RATE = RATE_WINDOW_S + DETECT_SLACK_S  # 1.1 s
R_MODE = HEARTBEAT_PERIOD_S + DETECT_SLACK_S  # 1.1 s
# a 20 % thrust loss is a 1.96 m/s^2 deficit: the window's mean passes the 1.5 m/s^2
# limit when 77 % of the window follows the onset; the window is the monitor's limit
R_SINK = SINK_WINDOW_S + DETECT_SLACK_S  # 0.3 s
SINK = "thrust below the model"
H_PX4_LINK = PX4_OF_LOSS_S + HANDOVER_S  # 1.5 s: PX4 holds on its own
H_LOST = R_LOST + HANDOVER_S  # 1.1 s
NOT_MEASURED = ("link.hover_throttle=value", "link.hover_throttle_value=0.365")

ROWS: tuple[Row, ...] = (
    # --- link ------------------------------------------------------------------------
    Row("link outage 0.3 s", "px4", (F("link_outage", MID, MID + 0.3),),
        _fs(STALE, R_STALE, min(0.3, PX4_OF_LOSS_S) + HANDOVER_S),
        note="longer than the 0.2 s stale limit; the daemon's hold request goes out when "
        "the link returns at +0.3 s"),
    Row("link outage 1.5 s", "px4", (F("link_outage", MID, MID + 1.5),),
        _fs(STALE, R_STALE, H_PX4_LINK), note="PX4 holds on its own after COM_OF_LOSS_T 1 s"),
    Row("link outage 5 s", "px4", (F("link_outage", MID, MID + 5.0),),
        _fs(STALE, R_STALE, H_PX4_LINK), linger_s=7.0,
        note="heartbeat also lost (3 s); the link returns at +5 s: no re-engage"),
    Row("link outage 1.5 s", "ardupilot", (F("link_outage", MID, MID + 1.5),),
        _fs(STALE, R_STALE, 1.5 + HANDOVER_S), ci=True,
        note="no offboard-loss mode change on "
        "ArduPilot: BRAKE requested when the link returns"),
    Row("packet loss 10 %", "px4", (F("link_loss", EARLY, probability=0.1),), _conv()),
    Row("packet loss 30 %", "px4", (F("link_loss", MID, probability=0.3),),
        _fs(STALE, R_RATE, R_RATE + HANDOVER_S),
        note="ATTITUDE at ~70 Hz < 80 % of 100 Hz: the rate monitor"),
    Row("packet loss 50 %", "px4", (F("link_loss", MID, probability=0.5),),
        _fs(STALE, R_RATE, R_RATE + HANDOVER_S)),
    Row("latency 20 ms", "px4", (F("link_latency", EARLY, latency_s=0.02),), _conv()),
    Row("latency 50 ms", "px4", (F("link_latency", EARLY, latency_s=0.05),), _conv()),
    Row("latency 150 ms", "px4", (F("link_latency", EARLY, latency_s=0.15),), _conv()),
    # --- camera ----------------------------------------------------------------------
    Row("camera latency jitter 0-200 ms", "px4",
        (F("camera_jitter", EARLY, jitter_s=0.2),), _conv(),
        note="frames keep their capture stamps (X-Timestamp-Us): the daemon pairs each "
        "with the attitude of its capture time; 200 ms < target_lost_max_s 0.5 s"),
    Row("camera frame rate halves (30 -> 15 Hz)", "px4",
        (F("camera_rate", EARLY, rate_scale=0.5),), _conv(),
        note="a camera dropping to half rate mid-flight (exposure, USB bandwidth)"),
    Row("camera freeze 0.5 s (re-stamped)", "px4", (F("camera_freeze", LATE, LATE + 0.5),),
        _conv(settle=False, excursion_m=SENSE_TRANSIENT_M), servo_s=34.0,
        note="not detected: new seq / time on the old image; the law flies on it"),
    Row("camera freeze 2 s (re-stamped)", "px4", (F("camera_freeze", LATE, LATE + 2.0),),
        _conv(settle=False, excursion_m=SENSE_TRANSIENT_M), servo_s=34.0,
        note="not detected"),
    Row("camera freeze 0.5 s (stamps stuck)", "px4",
        (F("camera_freeze", LATE, LATE + 0.5, stamps="repeat"),),
        _fs(LOST, R_LOST, H_LOST), servo_s=34.0,
        note="X-Timestamp-Us repeats: the frame age grows past target_lost_max_s 0.5 s"),
    Row("camera freeze 2 s (stamps stuck)", "px4",
        (F("camera_freeze", MID, MID + 2.0, stamps="repeat"),), _fs(LOST, R_LOST, H_LOST),
        ci=True),
    Row("one mark occluded", "px4", (F("occlusion", MID, marks=(0,)),),
        _fs(LOST, R_LOST, H_LOST)),
    Row("target out of view", "px4", (F("out_of_view", MID),), _fs(LOST, R_LOST, H_LOST)),
    Row("target out of view", "ardupilot", (F("out_of_view", MID),),
        _fs(LOST, R_LOST, H_LOST)),
    # --- vehicle, sensors, wind ------------------------------------------------------
    Row("wind gust 3 m/s", "px4", (F("wind_gust", LATE, LATE + 6.0, W_m_s=GUST, ramp_s=1.0),),
        _conv(settle=False, excursion_m=GUST_M), servo_s=46.0),
    Row("wind gust 3 m/s", "ardupilot",
        (F("wind_gust", LATE, LATE + 6.0, W_m_s=GUST, ramp_s=1.0),),
        _conv(settle=False, excursion_m=GUST_M), servo_s=46.0),
    # thrust off by +-20 %: the true thrust scaled from t = 0. The product measures the
    # hover throttle while the autopilot holds (link.hover_throttle: measure) ...
    Row("thrust scale +20 % (hover measured)", "px4", (F("thrust_scale", 0.0, scale=1.2),),
        _conv()),
    Row("thrust scale -20 % (hover measured)", "px4", (F("thrust_scale", 0.0, scale=0.8),),
        _conv()),
    Row("thrust scale -20 % (hover measured)", "ardupilot",
        (F("thrust_scale", 0.0, scale=0.8),), _conv()),
    # ... without the measurement (the unscaled hover throttle, 0.365, given as a value) the
    # 20 % thrust-model error is the in-flight hover estimate's (companion.daemon.
    # hover_adapt, from the autopilot's vertical speed): it converges as with the hover
    # measured, and loses no more height than a failsafe may. (Before the estimate: the
    # target-lost failsafe climbing, the sink monitor's sinking; docs/reliability.md.)
    Row("thrust model +20 % (not measured)", "px4", (F("thrust_scale", 0.0, scale=1.2),),
        _conv(sink_m=FS_SINK_M), daemon_set=NOT_MEASURED),
    Row("thrust model -20 % (not measured)", "px4", (F("thrust_scale", 0.0, scale=0.8),),
        _conv(sink_m=FS_SINK_M), daemon_set=NOT_MEASURED, ci=True),
    # beyond what the estimate may absorb (a thrust 40 % short needs 1.67 x the hover
    # throttle, the estimate stops at 1.35 x): the sink monitor, against the bound's model
    Row("thrust model -40 % (not measured)", "px4", (F("thrust_scale", 0.0, scale=0.6),),
        _fs(SINK, None, HANDOVER_S), daemon_set=NOT_MEASURED,
        note="the fault acts from boot: no reaction bound; hold and excursion from the "
        "failsafe, height below the goal's"),
    Row("thrust step -40 % (after convergence)", "px4", (F("thrust_scale", LATE, scale=0.6),),
        _fs(SINK, R_SINK, R_SINK + HANDOVER_S), servo_s=40.0,
        note="a loss the hover estimate cannot absorb: the sink monitor hands over"),
    # the estimate off (daemon.hover_adapt.enabled: false): the sink monitor hands the
    # -20 % over, as before the estimate
    Row("thrust model -20 % (not measured, hover estimate off)", "px4",
        (F("thrust_scale", 0.0, scale=0.8),), _fs(SINK, None, HANDOVER_S),
        daemon_set=(*NOT_MEASURED, "daemon.hover_adapt.enabled=false"), ci=True,
        note="the fault acts from boot: no reaction bound; hold and excursion from the "
        "failsafe, height below the goal's"),
    # a sudden loss (battery sag, payload) after convergence: the estimate's bandwidth is
    # boosted by the prediction error; the error after the onset and the height lost are
    # bounded as a failsafe's would be (the sink monitor's deficit trips only beyond the
    # estimate's +35 %: tests/test_sim_one_controller.py)
    Row("thrust step -20 % (after convergence)", "px4", (F("thrust_scale", LATE, scale=0.8),),
        _conv(settle=False, excursion_m=FS_EXCURSION_M, sink_m=FS_SINK_M), servo_s=40.0,
        note="a sudden loss (battery sag, payload): the hover estimate follows it from the "
        "autopilot's vertical speed"),
    Row("gyro bias 0.02 rad/s", "px4",
        (F("gyro_bias", EARLY, bias_B_rad_s=(0.02, 0.02, 0.02)),), _conv()),
    # --- the companion computer ------------------------------------------------------
    Row("daemon CPU-starved (60 ms stalls, 30 %)", "px4", (), _conv(),
        starve=Starve(stop_s=0.06, period_s=0.2),
        note="a loaded board: every stall shorter than every monitor limit (0.2 s stale, "
        "0.5 s target lost), so no failsafe is acceptable either; real time (the stalls "
        "are wall time), bounds in the autopilot's clock"),
    # --- processes and the pilot -------------------------------------------------------
    Row("autopilot reboot (emulator restarted)", "px4", (),
        Expect(AUTOPILOT_RESTART, react_s=R_STALE)),
    Row("daemon SIGKILL and restart", "px4", (),
        Expect(DAEMON_RESTART, hold_s=H_PX4_LINK, excursion_m=FS_EXCURSION_M,
               sink_m=FS_SINK_M), note="PX4 holds after COM_OF_LOSS_T 1 s"),
    Row("daemon SIGKILL and restart", "ardupilot", (),
        Expect(DAEMON_RESTART, hold="level", hold_s=AP_GUID_TIMEOUT_S + HANDOVER_S,
               excursion_m=FS_EXCURSION_M, sink_m=FS_SINK_M),
        note="GUID_TIMEOUT 3 s: levelled, altitude held, still GUIDED_NOGPS; the "
        "restarted daemon, finding the session marker, requests BRAKE for the orphaned "
        "mode"),
    Row("pilot mode switch", "px4", (F("pilot_mode", MID, mode="POSCTL"),),
        Expect(PASSIVE, react_s=R_MODE, cause="left the control mode",
               excursion_m=FS_EXCURSION_M, hold="pilot", hold_s=HANDOVER_S,
               sink_m=FS_SINK_M)),
    Row("pilot mode switch", "ardupilot", (F("pilot_mode", MID, mode="ALT_HOLD"),),
        Expect(PASSIVE, react_s=R_MODE, cause="left the control mode",
               excursion_m=FS_EXCURSION_M, hold="pilot", hold_s=HANDOVER_S,
               sink_m=FS_SINK_M)),
)
