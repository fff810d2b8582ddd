"""The daemon's side of the hand-over (docs/daemon.md#hand-over): which safe mode, mode
requests confirmed by COMMAND_ACK, whether the law would trip at once if it engaged now,
the session marker and an orphaned control mode.

A mixin of :class:`companion.daemon.runner.Daemon` (edge code: it sends on the link and
prints); the decisions are pure (:mod:`companion.link.safemode`,
:mod:`companion.link.modeack`, :mod:`companion.daemon.states`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from companion.daemon import lawrun, session_marker
from companion.daemon.inbound import say
from companion.daemon.states import Phase
from companion.ibvs.features import Features
from companion.link import safemode
from companion.link.autopilot import Flavour, ModeKind
from companion.link.modeack import ModeRequests

SAFE_SETTLE_S = 3.0  # autopilot seconds of telemetry before the safe mode is announced
POSITION_FRESH_S = 3.0  # a position estimate older than this is none
EKF_POS_FLAGS = 8 | 16  # EKF_POS_HORIZ_REL | EKF_POS_HORIZ_ABS


def safety_params(flavour: Flavour) -> tuple[str, ...]:
    """Parameters read at start for the safe-mode choice and its warnings."""
    if flavour is Flavour.PX4:
        return ("COM_OBL_RC_ACT", "RC_MAP_THROTTLE")
    return ("RC3_MIN", "RC3_MAX", "THR_DZ", "RCMAP_THROTTLE")


class HandoverMixin:
    """State: ``modereq`` (DO_SET_MODE awaiting ACK), the sensors the safe mode depends on
    (``pos_t``, ``ekf_pos``, ``rc_throttle_us``), ``safe_choice`` and what was announced."""

    def _handover_init(self: Any) -> None:
        self.modereq = ModeRequests()
        self.mode_by_ack = False
        self.pos_t: float | None = None  # autopilot time of the newest LOCAL_POSITION_NED
        self.ekf_pos: bool | None = None  # EKF_STATUS_REPORT's horizontal position flags
        self.rc_throttle_us: int | None = None
        self.rc_t: float | None = None
        self.safe_choice: safemode.SafeChoice | None = None
        self.safe_said: str | None = None
        self.first_t: float | None = None
        self.engage_takeover = self.rc.daemon.takeover
        self.param_set_t: dict[str, float] = {}
        self.param_hold_said: str | None = None

    # ------------------------------------------------------------- the safe mode
    def _sensors(self: Any, t: float) -> safemode.Sensors:
        if self.ekf_pos is not None:
            has_pos: bool | None = self.ekf_pos
        elif self.pos_t is not None and t - self.pos_t <= POSITION_FRESH_S:
            has_pos = True
        else:
            has_pos = None if self.first_t is None or t - self.first_t < SAFE_SETTLE_S \
                else False
        rc = self.rc_throttle_us if self.rc_t is not None and t - self.rc_t <= \
            POSITION_FRESH_S else None
        return safemode.Sensors(has_pos, rc, dict(self.params))

    def _update_safe(self: Any, t: float) -> None:
        """Choose the safe mode for the sensors now; announce it (stdout + STATUSTEXT)
        once telemetry has settled, and again whenever the choice or a warning changes."""
        if self.first_t is None:
            self.first_t = t
        c = safemode.choose(self.prof.flavour, self.rc.link.safe_mode, self._sensors(t))
        self.safe_choice = c
        if c.mode != self.prof.safe_mode_name:
            self.prof = replace(self.prof, safe_mode=c.mode)
            self.mode = self.prof.mode_kind(self.mode_name)
        if t - self.first_t < SAFE_SETTLE_S:
            return
        line = c.line()
        if line != self.safe_said:
            self.safe_said = line
            self._status(f"t={t:.2f} {line}", 6 if c.safe and not c.warnings else
                         4 if c.safe else 2)

    # ------------------------------------------------------------- mode requests
    def _request_mode(self: Any, which: str, t: float) -> None:
        """Send DO_SET_MODE for ``which`` ("control" | "safe") unless one for the same
        mode waits for its COMMAND_ACK."""
        req = self.prof.control_request() if which == "control" else self.prof.safe_request()
        if not self.modereq.may_send(req.name, t, self.rc.daemon.machine.mode_ack_timeout_s):
            return
        self.link.set_mode(req)
        self.modereq = self.modereq.sent(req.name, t, self.mode_name)
        say(f"t={t:.2f} requested {req.name}")

    def _mode_ack(self: Any, result: int, t: float) -> None:
        self.modereq, ok, why = self.modereq.on_ack(result, t)
        if ok is not None:
            if ok != self.mode_name:
                say(f"autopilot mode {self.mode_name} -> {ok} (COMMAND_ACK, t={t:.2f})")
            self.mode_name, self.mode = ok, self.prof.mode_kind(ok)
            self.mode_by_ack = True
        elif why is not None:
            self._status(f"t={t:.2f} {why}", 4)

    def _heartbeat_mode(self: Any, name: str, t: float) -> bool:
        """False for a heartbeat sent before an acknowledged switch (ignored)."""
        self.modereq, use = self.modereq.heartbeat(name, t)
        if use and name != self.mode_name:
            self.mode_by_ack = False
        return bool(use)

    # ------------------------------------------------------------- parameters
    def _ensure_params(self: Any, t: float) -> None:
        """Set the parameters the daemon needs (ArduPilot: GUID_OPTIONS bit 3, GUID_TIMEOUT
        0.5 s; PX4: COM_OBL_RC_ACT 5 = Hold on offboard loss), at most
        every 0.5 s until the echo verifies them. Not while another controller flies
        GUIDED / GUIDED_NOGPS and no engage is pending: the bit changes what that
        controller's thrust means (a climb rate becomes a throttle)."""
        for name, v in self.prof.required_params():
            got = self.params.get(name)
            if got is not None and self.prof.param_ok(name, v, got):
                continue
            pending = self.ms.engage_pending or self.engage_event or self.engage_flag
            if self.mode_name in ("GUIDED", "GUIDED_NOGPS") and not pending and \
                    self.ms.phase not in (Phase.PRESTREAM, Phase.ENGAGING, Phase.SERVO):
                if self.param_hold_said != name:
                    self.param_hold_said = name
                    self._status(f"t={t:.2f} warning: {name} = {got} is not set while "
                                 f"another controller flies {self.mode_name} (it would "
                                 "change what that controller's thrust means); it is set "
                                 "when an engage arrives", 4)
                continue
            if t - self.param_set_t.get(name, -1e9) >= 0.5:
                self.param_set_t[name] = t
                self.link.param_set(name, *self.prof.param_wire(name, v))

    # ------------------------------------------------------------- engage checks
    def _prereq(self: Any, feats: Features | None, engaging: bool) -> tuple[bool, str]:
        if self.hover_throttle is None:
            why = self.hover.problem(self.rc.daemon.hover) or "pending"
            if self.mode not in (ModeKind.SAFE, ModeKind.HOLD, ModeKind.CONTROL):
                why = f"the vehicle is in {self.mode_name}, not a steady hover"
            elif self.att_tgt_frozen:
                why = ("ATTITUDE_TARGET does not advance (PX4 freezes it under rate "
                       "setpoints in OFFBOARD): hover in Hold or Position first, or set "
                       "link.hover_throttle: param")
            return False, f"hover throttle not measured yet: {why}"
        if self.first_t is None or self.safe_said is None:
            return False, ("safe mode not chosen yet (telemetry settling for "
                           f"{SAFE_SETTLE_S:g} s)")
        sk = self.rc.daemon.sink
        if sk.enabled and (self.climb_t is None or self.last_tick is None
                           or self.last_tick - self.climb_t > sk.stale_s):
            return False, ("no vertical speed from the autopilot (VFR_HUD) for the sink "
                           "monitor (daemon.sink; daemon.sink.enabled: false turns it off)")
        for name, v in self.prof.required_params():
            got = self.params.get(name)
            if got is None or not self.prof.param_ok(name, v, got):
                return False, f"parameter {name} not verified (set to {v:g}, no echo yet)"
        if engaging:
            why = self._law_problem(feats)
            if why is not None:
                return False, why
        return True, ""

    def _law_problem(self: Any, feats: Features | None) -> str | None:
        """Why the law's own monitors would trip at once if it engaged on this tick."""
        if feats is None or self.inp is None:
            return f"features refused: {self.feature_error or 'no usable image'}"
        lam = float(feats.lambda_min_Q)
        # the thresholds a session engaged on this image would have
        fp = self.sp.failsafe.for_session(lam)
        if not lam > fp.sigma_min:
            return (f"Q > sigma I fails: lambda_min(Q) = {lam:.3g} <= "
                    f"daemon.failsafe.sigma_min {fp.sigma_min:g} (the target is too small "
                    "or seen too obliquely: move closer to the desired pose)")
        inp = replace(self.inp, init=True)
        out, fault, sess = lawrun.step(self.sp, lawrun.start(self.sp, inp, feats), inp, feats)
        if fault is not None:
            return f"the law fails at engage: {fault}"
        assert out is not None
        d1 = float(np.linalg.norm(out.terms.delta1))
        if not d1 < fp.delta1_max or not math.isfinite(d1):
            return (f"|delta1| = {d1:.3g} already past daemon.failsafe.delta1_max "
                    f"{fp.delta1_max:g} (the image is too far from the desired one: move "
                    "closer to the desired pose)")
        if sess.fs.tripped:
            return f"the failsafe would trip at once: {sess.fs.tripped}"
        return None

    # ------------------------------------------------------------- session marker, orphan
    def _session_marker(self: Any, src: Phase, dst: Phase, t: float) -> None:
        """Written at engage; it stays after FAILSAFE / PASSIVE: only a servo ended on
        request (DONE) lets a restarted daemon use --engage again."""
        sf = self.rc.daemon.session_file
        err = None
        if dst is Phase.SERVO:
            err = session_marker.mark(sf, t, self.rc.daemon.tlog)
        elif src is Phase.SERVO and dst is Phase.DONE:
            err = session_marker.clear(sf)
        if err:
            self._status(f"warning: {err}", 4)

    def _orphan(self: Any, t: float, phase: Phase) -> None:
        """After a predecessor died mid-session, an autopilot still in OFFBOARD / GUIDED
        has nobody commanding it (ArduPilot's GUID_TIMEOUT only levels it, with no
        position hold): request the safe mode until it leaves the control mode, unless
        this run has engaged meanwhile."""
        if self.orphan_t is None or self.hb_t is None:
            return
        if phase in (Phase.PRESTREAM, Phase.ENGAGING, Phase.SERVO) or \
                self.mode is not ModeKind.CONTROL:
            self.orphan_t = None
            return
        if t - self.orphan_t >= self.rc.daemon.machine.safe_retry_s:
            self.orphan_t = t
            self._request_mode("safe", t)
            self._status(f"t={t:.2f} autopilot left in {self.mode_name} by the previous "
                         f"run: requested {self.prof.safe_mode_name}", 4)
