"""`companion run`: the edge that wires the link, the camera, the law and the tlog.

One thread runs the loop (the camera has its own reader thread). Everything keys on the
autopilot's clock: ATTITUDE's ``time_boot_ms`` fills the attitude history and drives the
setpoint tick (every ``1 / controller.rate_hz`` of autopilot time, so an emulator's
``--speed`` is followed); frame capture times come from the stream's headers (autopilot
clock) or from the receive time mapped through :class:`companion.link.clock.ClockMap`
minus the configured latency. At each tick the newest frame's bearings are re-expressed
in the current body frame (attitude at capture by slerp), the features computed, the law
stepped, the state machine advanced, and a setpoint sent if it says so.
"""

from __future__ import annotations

import math
import os
import signal
import sys
from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from companion.daemon import hover_adapt, lawrun, logmsgs, session_marker
from companion.daemon.attitude import AttitudeHistory
from companion.daemon.config import RunConfig
from companion.daemon.edges import make_frame_processor, make_link
from companion.daemon.framesync import FrameSync
from companion.daemon.handover import HandoverMixin, safety_params
from companion.daemon.hover import HoverEstimate
from companion.daemon.hover_adapt import HoverAdaptState
from companion.daemon.inbound import InboundMixin
from companion.daemon.inbound import say as _log
from companion.daemon.latency import LatencyStats
from companion.daemon.lockstep import LOCKSTEP_CAMERA_READ_TIMEOUT_S, Lockstep, LockstepError
from companion.daemon.loop import LoopMixin
from companion.daemon.measure import Measurement
from companion.daemon.sdnotify import Notifier
from companion.daemon.sink import SinkState
from companion.daemon.states import Decision, Inputs, MachineState, Phase, RcSwitch, advance
from companion.ibvs import law_kernels
from companion.ibvs.features import FeatureError, Features, derotate_bearings
from companion.ibvs.law import LawOutput
from companion.jit import describe as describe_kernels
from companion.link import safemode
from companion.link.autopilot import (
    AutopilotProfile,
    ModeKind,
)
from companion.link.clock import ClockMap
from companion.link.mavlink_io import AsyncTlog, LinkError
from companion.logs.tlog_rotate import numbered, rotate
from companion.vision.calibration import load_calibration
from companion.vision.camera import CameraError, CameraReader, open_camera


class Daemon(HandoverMixin, InboundMixin, LoopMixin):
    def __init__(self, rc: RunConfig, engage: bool = False, duration_s: float = 0.0,
                 lockstep: bool = False) -> None:
        self.rc = rc
        self.lockstep = lockstep  # --lockstep: the simulator drives the clock
        self.ls: Lockstep | None = None
        self.c = rc.controller
        self.engage_flag = engage  # --engage: one explicit engage event at start
        self.max_servo_s = duration_s or rc.daemon.max_servo_s
        self.stop_reason: str | None = None
        self.ms = MachineState()
        # systemd's Type=notify and watchdog (a no-op outside systemd)
        self.notify = Notifier.from_env(os.environ, lambda t: _log(f"warning: {t}"))
        self.sp = lawrun.SessionParams.from_daemon(rc.controller, rc.daemon,
                                                   rc.link.attitude_stale_s)
        _log(f"law and feature kernels: {describe_kernels(law_kernels.KERNELS.compiled)}")
        self.sess: lawrun.Session | None = None
        self.inp: lawrun.TickInput | None = None  # the current tick's law input
        self.att_rpy = (0.0, 0.0, 0.0)  # newest ATTITUDE roll, pitch, yaw (as received)
        self.bad_values = 0  # messages dropped for non-finite fields
        self.pull = False  # a new frame waits for the next ATTITUDE to tick at once
        self.orphan_t: float | None = None  # last safe-mode request for an orphaned mode
        self.clock = ClockMap()
        self.hist = AttitudeHistory()
        self.omega = np.zeros(3)
        self.att_times: list[float] = []
        self.hb_t: float | None = None
        self.mode = ModeKind.OTHER
        self.mode_name = "?"
        self.armed = False
        self.hover = HoverEstimate()
        self.sink = SinkState()  # the sink monitor while servoing (companion.daemon.sink)
        # the in-flight hover estimate while servoing (companion.daemon.hover_adapt)
        self.hadapt: HoverAdaptState | None = None
        self.throttle_sent: float | None = None  # the law's last throttle (SERVO)
        self.climb_t: float | None = None  # autopilot time of the last VFR_HUD
        self.hover_throttle: float | None = None
        if rc.link.hover_throttle == "value":
            self.hover_throttle = float(lawrun.f32(rc.link.hover_throttle_value))
        self.params: dict[str, float] = {}
        self.meas_count = 0
        cam = rc.camera
        self.sync = FrameSync(self.hist, cam.timestamps == "auto", cam.latency_s)
        self.engage_event = False
        self.rc_switch = RcSwitch(rc.daemon.engage_rc_threshold_us)
        self.next_tick: float | None = None
        self.last_tick: float | None = None
        self.setpoints = 0
        self.tick_due: float | None = None
        self.loop_max_gap_s = 0.0
        self._t_prev_it = 0.0
        self.max_drain = 0
        self.lat = LatencyStats()
        self.feature_error = ""  # why the newest image gave no features
        self.att_tgt_frozen = False  # ATTITUDE_TARGET's time stopped (PX4 OFFBOARD rates)
        self.att_tgt_last: tuple[int, float] | None = None  # (time_boot_ms, local s)
        self.seen_t: dict[str, float] = {}  # autopilot time each optional stream was seen
        self._handover_init()

    # ----------------------------------------------------------------- set-up
    def run(self) -> int:
        rc = self.rc
        # small frames: cv2's worker pool costs more CPU than it saves, and would contend
        # with the control loop for the companion board's cores
        cv2.setNumThreads(1)
        # a SIGKILL loses at most ~100 ms: queue thread every 20 ms, kernel every 50 ms.
        # Opened and written on the tlog thread: a full, read-only or failing disk is a
        # warning (_tlog_problem), never a wait or an error of the control loop
        path = self._rotate_tlogs(rc.daemon.tlog)
        d = rc.daemon
        # the session's own tlog capped too: a full part is moved aside as the earlier
        # sessions' are (companion.1.tlog, ...) and the next begins with the config record
        tlog = AsyncTlog.open(path, on_problem=self._tlog_problem, append=False,
                              flush_interval_s=0.05, max_bytes=int(d.tlog_max_mb * 1e6),
                              rollover=lambda: self._keep_tlogs(path)) if path else None
        try:
            return self._run(tlog)
        finally:
            self.notify.stopping(f"stopped ({self.ms.phase.name})")
            if tlog is not None:
                for text in tlog.close():
                    _log(f"warning: {text}")

    def _rotate_tlogs(self, path: str) -> str:
        """Keep the previous sessions' tlogs (companion.logs.tlog_rotate); the path this
        session writes: the configured one, or, when the rotation failed, a new name
        beside it (an earlier flight's log is never overwritten)."""
        if not path:
            return path
        try:
            for note in self._keep_tlogs(path):
                _log(f"tlog: {note}")
        except OSError as exc:
            alt = numbered(path, os.getpid())
            _log(f"warning: cannot keep the previous tlog {path} ({exc.strerror or exc}); "
                 f"this session's tlog is {alt}")
            return alt
        return path

    def _keep_tlogs(self, path: str) -> list[str]:
        """Move ``path`` and the earlier tlogs up one, within the keep limits: before a
        session, and when this session's part reaches ``daemon.tlog_max_mb``."""
        d = self.rc.daemon
        return rotate(path, d.tlog_keep, int(d.tlog_keep_total_mb * 1e6))

    def _tlog_problem(self, text: str) -> bool:
        """AsyncTlog's report hook (control thread): a warning on stdout and STATUSTEXT,
        held back (False) until the autopilot link is up so that a ground station sees it."""
        link = getattr(self, "link", None)
        if link is None or link.peer is None:
            return False
        self._status(f"warning: {text}", 4)
        return True

    def _run(self, tlog: AsyncTlog | None) -> int:
        rc = self.rc
        lk = rc.link
        link = make_link(rc, tlog)
        self.link = link
        if self.lockstep:
            self.ls = Lockstep(link, first_timeout_s=lk.connect_timeout_s)
        for m in logmsgs.config_messages(lawrun.params_json(self.sp, lk.attitude_stale_s)):
            link.log_only(m, header=True)
        try:
            peer = link.wait_autopilot(lk.connect_timeout_s, lk.autopilot)
        except LinkError as exc:
            _log(f"error: {exc}")
            link.close()
            return 3
        self.prof = AutopilotProfile(peer.flavour, lk.safe_mode)
        _log(f"autopilot {peer.flavour.value} sysid {peer.system_id} on {lk.url}; "
             f"control {self.prof.control_mode}; the safe mode is chosen once telemetry "
             f"has settled ({'link.safe_mode ' + lk.safe_mode if lk.safe_mode else 'auto'})")
        stale = session_marker.stale_session(rc.daemon.session_file)
        if stale is not None:
            self.engage_flag = False
            self.orphan_t = -1e9  # hand an orphaned control mode back (see _orphan)
            self._status(f"warning: the previous run did not end its session ({stale}; "
                         f"marker {rc.daemon.session_file}): coming up passive, --engage "
                         "ignored; engage by command or RC switch", 4)
        if self.c.unproven:
            self._status("warning: gains outside the paper's proof (12): "
                         + "; ".join(self.c.unproven), 4)
        cam = rc.camera
        calib = load_calibration(cam.calibration)
        proc = make_frame_processor(rc, calib)
        try:
            # lockstep: the simulator may take longer than camera.read_timeout_s of wall
            # time for 33 ms of its own on a loaded machine; a stalled stream is the
            # target-lost monitor's (simulated time), a dead simulator Lockstep's
            self.cam: CameraReader[Measurement] = open_camera(
                cam.source, proc, cam.open_timeout_s,
                LOCKSTEP_CAMERA_READ_TIMEOUT_S if self.lockstep else cam.read_timeout_s,
                cam.timestamp_headers, cam.capture)
            self.cam.wait_first(cam.open_timeout_s)
        except CameraError as exc:
            _log(f"error: {exc}")
            link.close()
            return 4
        _log(f"camera {cam.source}: {self.cam.describe()}" + (
            "" if cam.timestamps == "auto" else
            f"; camera.timestamps latency: stamped receive - {1e3 * cam.latency_s:.0f} ms"))
        self.streams = self.prof.streams(lk.attitude_rate_hz)
        link.request_streams(self.prof, self.streams)
        link.param_request(self.prof.hover_param)
        for name in safety_params(peer.flavour):
            link.param_request(name)
        for name, _ in self.prof.required_params():  # set by _ensure_params
            link.param_request(name)
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            return self._loop()
        except LockstepError as exc:
            _log(f"error: {exc}")
            return 3
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.cam.close()
            link.close()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.stop_reason = f"stopped by signal {signum}"

    def _status(self, text: str, severity: int = 6) -> None:
        _log(text)
        self._st_id = getattr(self, "_st_id", 0) + 1
        try:
            for m in logmsgs.statustexts("companion: " + text, severity, self._st_id):
                self.link.conn.mav.send(m)
        except (OSError, LinkError):
            pass

    # ----------------------------------------------------------------- messages
    # ----------------------------------------------------------------- tick
    def _tick(self, t: float, now: float) -> None:
        t = lawrun.tick_time_s(t)
        dt = 1.0 / self.c.rate_hz
        nt = self.next_tick if self.next_tick is not None else t
        self.next_tick = nt + dt if t - nt < dt else t + dt
        self.last_tick = t
        lk = self.rc.link
        att_new = self.hist.newest_t_s
        att_ok = att_new is not None and t - att_new <= lk.attitude_stale_s
        rate = self._att_rate()
        att_ok = att_ok and rate is not None and rate >= lk.attitude_rate_min_ratio * \
            lk.attitude_rate_hz
        link_ok = self.hb_t is not None and t - self.hb_t <= lk.heartbeat_timeout_s
        feats: Features | None = None
        age = None
        self.inp = None
        sf = self.sync.latest
        if sf is not None and att_new is not None:
            age = t - sf.t_cap_s
            R_now = self.hist.newest()
            p_now = lawrun.f32(derotate_bearings(sf.bearings_B, sf.R_WB_cap, R_now))
            self.inp = lawrun.TickInput(t, self.att_rpy, tuple(self.omega.tolist()), p_now,
                                        self._hover_now(), False,
                                        float(lawrun.f32(age)))
            try:
                feats = lawrun.features(self.inp, self.sp,
                                        self.sess if self.ms.phase is Phase.SERVO else None)
                self.feature_error = ""
            except FeatureError as exc:
                if str(exc) != self.feature_error:
                    _log(f"features refused: {exc}")
                self.feature_error = str(exc)
                age, self.inp = None, None
        out, fault = None, None
        if self.ms.phase is Phase.SERVO and feats is not None and self.sess is not None:
            out, fault = self._law_step(feats)
        if self.max_servo_s and self.sess is not None and \
                t - self.sess.t_start_s >= self.max_servo_s:
            self.stop_reason = self.stop_reason or f"servoed {self.max_servo_s:.1f} s"
        self._update_safe(t)
        engage = self.engage_event or self.engage_flag
        if engage or self.ms.engage_pending:
            self._ensure_params(t)
        prereq, detail = self._prereq(feats, engage or self.ms.engage_pending)
        trip = (self.sess.fs.tripped or self.sink.tripped) if self.ms.phase is Phase.SERVO \
            and self.sess else None
        inp = Inputs(t, link_ok, att_ok, self.armed, self.mode, age, prereq, detail, engage,
                     fault, trip, self.stop_reason, takeover=self.engage_takeover,
                     mode_name=self.mode_name, mode_by_ack=self.mode_by_ack,
                     hold_modes=self.prof.hold_modes_text,
                     safe_mode=self.prof.safe_mode_name,
                     unattended=safemode.unattended_descent(self.prof.flavour,
                                                            self.mode_name, self._sensors(t)))
        d = advance(self.ms, inp, self.rc.daemon.machine)
        self._orphan(t, d.state.phase)
        self.engage_event = self.engage_flag = False  # the machine keeps it pending
        self.engage_takeover = self.rc.daemon.takeover
        self.ms = d.state
        if d.notice is not None:
            self._status(f"t={t:.2f} {d.notice}", 4)
        if d.transition is not None:
            tr = d.transition
            self._status(f"t={t:.2f} {tr.src.name} -> {tr.dst.name}: {tr.reason}",
                         4 if tr.dst in (Phase.FAILSAFE, Phase.PASSIVE) else 6)
            self._session_marker(tr.src, tr.dst, t)
        self.link.log_only(logmsgs.nvf(t, "state", float(self.ms.phase.value)))
        self._act(d, t, feats, out, age)

    def _law_step(self, f: Features) -> tuple[LawOutput | None, str | None]:
        """One law step on ``self.inp`` (logged first: replay re-runs every step)."""
        assert self.sess is not None and self.inp is not None
        self.link.log_only(logmsgs.input_message(self.inp))
        out, fault, self.sess = lawrun.step(self.sp, self.sess, self.inp, f)
        return out, fault

    def _act(self, d: Decision, t: float, feats: Features | None, out: LawOutput | None,
             age: float | None) -> None:
        if d.request is not None:
            self._request_mode(d.request, t)
        if d.init_law and feats is not None and self.inp is not None:
            assert self.hover_throttle is not None
            self.inp = replace(self.inp, init=True)
            self.sess = lawrun.start(self.sp, self.inp, feats)
            self.hadapt = hover_adapt.start(self.inp.hover_throttle)
            self._status(f"t={t:.2f} law engaged; hover throttle {self.hover_throttle:.4f}")
            out, _ = self._law_step(feats)
        if self.ms.phase is not Phase.SERVO:
            if self.hadapt is not None and self.hadapt.h != self.hadapt.h_engage:
                self._status(f"t={t:.2f} hover throttle estimated in flight: "
                             f"{self.hadapt.h_engage:.4f} -> {self.hadapt.h:.4f} "
                             f"({self.hadapt.h / self.hadapt.h_engage - 1.0:+.1%})")
            self.sink, self.throttle_sent, self.hadapt = SinkState(), None, None
        if not d.send_setpoint:
            if self.ms.phase is not Phase.SERVO:
                self.sess = None
            return
        assert self.hover_throttle is not None
        if d.run_law and out is not None and feats is not None and self.sess is not None \
                and self.inp is not None:
            self.sess, cmd = lawrun.command(self.sp, self.sess, self.inp, out)
            self.link.set_attitude_target(int(t * 1000), cmd.omega_sent_B_rad_s,
                                          cmd.throttle)
            self.throttle_sent = cmd.throttle
            if self.sync.fresh and self.sync.latest is not None:  # first setpoint from it
                self.lat.e2e_s.append(self._now() - self.sync.latest.rx_monotonic_s)
                self.sync.fresh = False
            rec = logmsgs.TickRecord(t, self.ms.phase.value, out, feats,
                                     cmd.omega_sent_B_rad_s, cmd.throttle,
                                     age if age is not None else math.nan,
                                     cmd.tracking_corr_B_rad_s)
            for m in logmsgs.tick_messages(rec):
                self.link.log_only(m)
        else:
            self.link.set_attitude_target(int(t * 1000), np.zeros(3), self._hover_now())
        self.setpoints += 1

    def _hover_now(self) -> float:
        """The hover throttle the thrust map uses now: the in-flight estimate while
        servoing, else the measured (or configured) one; 0 before either exists."""
        if self.hadapt is not None:
            return float(lawrun.f32(self.hadapt.h))
        return self.hover_throttle or 0.0


def run_daemon(rc: RunConfig, engage: bool = False, duration_s: float = 0.0,
               lockstep: bool = False) -> int:
    """Run until stopped; returns the exit code (0 ok, 3 link error, 4 camera error).
    ``lockstep``: against ``sim-bridge serve --lockstep`` (:mod:`companion.daemon.lockstep`)."""
    try:
        return Daemon(rc, engage, duration_s, lockstep).run()
    except KeyboardInterrupt:
        return 0
    except (LinkError, CameraError) as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 3
